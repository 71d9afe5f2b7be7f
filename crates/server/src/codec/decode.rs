//! The msgpack-numpy decoder.

use rmp::Marker;
use vla_text::escape_controls;

use crate::codec::value::{DType, NdArray, NpScalar, Value};

/// Maximum nesting depth of arrays/maps accepted by [`decode`].
pub const MAX_DEPTH: usize = 64;

/// Why a msgpack message could not be decoded. Always one line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("truncated msgpack: needed {needed} more bytes at byte {offset}")]
    Truncated { offset: usize, needed: usize },
    #[error("invalid msgpack at byte {offset}: {reason}")]
    Invalid { offset: usize, reason: String },
    #[error("msgpack nesting deeper than {MAX_DEPTH} levels at byte {offset}")]
    TooDeep { offset: usize },
    #[error("{trailing} trailing bytes after the msgpack value (message is {total} bytes)")]
    Trailing { trailing: usize, total: usize },
    #[error("invalid numpy array: {0}")]
    NdArray(String),
}

/// Decode exactly one msgpack value spanning all of `bytes`.
pub fn decode(bytes: &[u8]) -> Result<Value, DecodeError> {
    let mut r = Reader { buf: bytes, pos: 0 };
    let v = r.value(0)?;
    if r.pos != bytes.len() {
        return Err(DecodeError::Trailing {
            trailing: bytes.len() - r.pos,
            total: bytes.len(),
        });
    }
    Ok(v)
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

enum Key {
    Str(String),
    Bin(Vec<u8>),
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let avail = self.buf.len() - self.pos;
        if n > avail {
            return Err(DecodeError::Truncated {
                offset: self.pos,
                needed: n - avail,
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn arr<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.arr::<1>()?[0])
    }
    fn u16(&mut self) -> Result<usize, DecodeError> {
        Ok(u16::from_be_bytes(self.arr()?) as usize)
    }
    fn u32(&mut self) -> Result<usize, DecodeError> {
        Ok(u32::from_be_bytes(self.arr()?) as usize)
    }
    fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }
    fn invalid(&self, offset: usize, reason: impl Into<String>) -> DecodeError {
        DecodeError::Invalid {
            offset,
            reason: reason.into(),
        }
    }
    fn string(&mut self, n: usize) -> Result<String, DecodeError> {
        let at = self.pos;
        let b = self.take(n)?;
        std::str::from_utf8(b)
            .map(str::to_owned)
            .map_err(|_| self.invalid(at, "string is not valid UTF-8"))
    }

    fn value(&mut self, depth: usize) -> Result<Value, DecodeError> {
        let at = self.pos;
        let m = Marker::from_u8(self.u8()?);
        Ok(match m {
            Marker::FixPos(n) => Value::Int(n as i64),
            Marker::FixNeg(n) => Value::Int(n as i64),
            Marker::Null => Value::Nil,
            Marker::True => Value::Bool(true),
            Marker::False => Value::Bool(false),
            Marker::U8 => Value::Int(self.u8()? as i64),
            Marker::U16 => Value::Int(self.u16()? as i64),
            Marker::U32 => Value::Int(self.u32()? as i64),
            Marker::U64 => {
                let v = u64::from_be_bytes(self.arr()?);
                i64::try_from(v).map(Value::Int).unwrap_or(Value::UInt(v))
            }
            Marker::I8 => Value::Int(i8::from_be_bytes(self.arr()?) as i64),
            Marker::I16 => Value::Int(i16::from_be_bytes(self.arr()?) as i64),
            Marker::I32 => Value::Int(i32::from_be_bytes(self.arr()?) as i64),
            Marker::I64 => Value::Int(i64::from_be_bytes(self.arr()?)),
            Marker::F32 => Value::Float(f32::from_be_bytes(self.arr()?) as f64),
            Marker::F64 => Value::Float(f64::from_be_bytes(self.arr()?)),
            Marker::FixStr(n) => Value::Str(self.string(n as usize)?),
            Marker::Str8 => {
                let n = self.u8()? as usize;
                Value::Str(self.string(n)?)
            }
            Marker::Str16 => {
                let n = self.u16()?;
                Value::Str(self.string(n)?)
            }
            Marker::Str32 => {
                let n = self.u32()?;
                Value::Str(self.string(n)?)
            }
            Marker::Bin8 => {
                let n = self.u8()? as usize;
                Value::Bin(self.take(n)?.to_vec())
            }
            Marker::Bin16 => {
                let n = self.u16()?;
                Value::Bin(self.take(n)?.to_vec())
            }
            Marker::Bin32 => {
                let n = self.u32()?;
                Value::Bin(self.take(n)?.to_vec())
            }
            Marker::FixArray(n) => self.array(n as usize, depth, at)?,
            Marker::Array16 => {
                let n = self.u16()?;
                self.array(n, depth, at)?
            }
            Marker::Array32 => {
                let n = self.u32()?;
                self.array(n, depth, at)?
            }
            Marker::FixMap(n) => self.map(n as usize, depth, at)?,
            Marker::Map16 => {
                let n = self.u16()?;
                self.map(n, depth, at)?
            }
            Marker::Map32 => {
                let n = self.u32()?;
                self.map(n, depth, at)?
            }
            Marker::FixExt1
            | Marker::FixExt2
            | Marker::FixExt4
            | Marker::FixExt8
            | Marker::FixExt16
            | Marker::Ext8
            | Marker::Ext16
            | Marker::Ext32 => return Err(self.invalid(at, "msgpack ext types are not supported")),
            Marker::Reserved => return Err(self.invalid(at, "reserved marker byte 0xc1")),
        })
    }

    fn array(&mut self, n: usize, depth: usize, at: usize) -> Result<Value, DecodeError> {
        if depth >= MAX_DEPTH {
            return Err(DecodeError::TooDeep { offset: at });
        }
        // every element takes at least one byte: never reserve more than that
        let mut v = Vec::with_capacity(n.min(self.remaining()));
        for _ in 0..n {
            v.push(self.value(depth + 1)?);
        }
        Ok(Value::Array(v))
    }

    fn key(&mut self) -> Result<Key, DecodeError> {
        let at = self.pos;
        match self.value(MAX_DEPTH)? {
            Value::Str(s) => Ok(Key::Str(s)),
            Value::Bin(b) => Ok(Key::Bin(b)),
            Value::Int(i) => Ok(Key::Str(i.to_string())),
            other => Err(self.invalid(
                at,
                format!("map key must be a string, got {}", other.describe()),
            )),
        }
    }

    fn map(&mut self, n: usize, depth: usize, at: usize) -> Result<Value, DecodeError> {
        if depth >= MAX_DEPTH {
            return Err(DecodeError::TooDeep { offset: at });
        }
        let mut entries: Vec<(String, Value)> = Vec::with_capacity(n.min(self.remaining() / 2));
        let mut special = false;
        let mut seen = std::collections::HashSet::new();
        for _ in 0..n {
            let kat = self.pos;
            let key = match self.key()? {
                Key::Str(s) => s,
                Key::Bin(b) => String::from_utf8(b)
                    .map_err(|_| self.invalid(kat, "bin map key is not UTF-8"))?,
            };
            let v = self.value(depth + 1)?;
            if key == "__ndarray__" || key == "__npgeneric__" {
                special = true;
            }
            if !seen.insert(key.clone()) {
                let key = escape_controls(&key);
                return Err(self.invalid(kat, format!("duplicate map key '{key}'")));
            }
            entries.push((key, v));
        }
        if special {
            return numpy_from_map(entries);
        }
        Ok(Value::Map(entries))
    }
}

fn take_entry(entries: &mut Vec<(String, Value)>, key: &str) -> Option<Value> {
    let i = entries.iter().position(|(k, _)| k == key)?;
    Some(entries.swap_remove(i).1)
}

fn dtype_of(entries: &mut Vec<(String, Value)>) -> Result<DType, DecodeError> {
    let s = match take_entry(entries, "dtype") {
        Some(Value::Str(s)) => s,
        Some(Value::Bin(b)) => String::from_utf8_lossy(&b).into_owned(),
        Some(other) => {
            return Err(DecodeError::NdArray(format!(
                "'dtype' must be a string, got {}",
                other.describe()
            )))
        }
        None => return Err(DecodeError::NdArray("missing 'dtype'".into())),
    };
    // Escaped: the peer's text goes into a one-line error reason.
    DType::parse(&s)
        .ok_or_else(|| DecodeError::NdArray(format!("unsupported dtype '{}'", escape_controls(&s))))
}

fn numpy_from_map(mut entries: Vec<(String, Value)>) -> Result<Value, DecodeError> {
    if take_entry(&mut entries, "__ndarray__").is_some() {
        let dtype = dtype_of(&mut entries)?;
        let data = match take_entry(&mut entries, "data") {
            Some(Value::Bin(b)) => b,
            Some(other) => {
                return Err(DecodeError::NdArray(format!(
                    "'data' must be bytes, got {}",
                    other.describe()
                )))
            }
            None => return Err(DecodeError::NdArray("missing 'data'".into())),
        };
        let shape = match take_entry(&mut entries, "shape") {
            Some(Value::Array(dims)) => dims
                .iter()
                .map(|d| match d {
                    Value::Int(i) if *i >= 0 => usize::try_from(*i).ok(),
                    _ => None,
                })
                .collect::<Option<Vec<usize>>>()
                .ok_or_else(|| {
                    DecodeError::NdArray("'shape' must be a list of non-negative ints".into())
                })?,
            Some(other) => {
                return Err(DecodeError::NdArray(format!(
                    "'shape' must be a list, got {}",
                    other.describe()
                )))
            }
            None => return Err(DecodeError::NdArray("missing 'shape'".into())),
        };
        return NdArray::new(dtype, shape, data)
            .map(Value::NdArray)
            .map_err(DecodeError::NdArray);
    }
    take_entry(&mut entries, "__npgeneric__");
    let dtype = dtype_of(&mut entries)?;
    let value = take_entry(&mut entries, "data")
        .ok_or_else(|| DecodeError::NdArray("numpy scalar without 'data'".into()))?;
    Ok(Value::NpScalar(NpScalar {
        dtype,
        value: Box::new(value),
    }))
}
