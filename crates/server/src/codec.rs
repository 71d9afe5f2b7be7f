//! msgpack + numpy codec, byte-compatible with `openpi_client.msgpack_numpy`.
//!
//! openpi packs a numpy array as a msgpack map whose keys are msgpack **bin**
//! (Python `bytes`): `{b"__ndarray__": True, b"data": <bin>, b"dtype": "<f4", b"shape": [..]}`
//! and a numpy scalar as `{b"__npgeneric__": True, b"data": <item>, b"dtype": "<f4"}`.
//! The Python side only recognises these maps when the keys are bin, so the
//! encoder always writes bin keys; the decoder accepts bin or str keys.
//!
//! The decoder is written against untrusted input: every length is checked
//! against the bytes actually present, nesting depth is bounded and nothing is
//! pre-allocated beyond what the remaining input could fill.

use rmp::encode as enc;
use rmp::Marker;
use std::fmt;

/// Maximum nesting depth of arrays/maps accepted by [`decode`].
pub const MAX_DEPTH: usize = 64;

/// A decoded msgpack value, with numpy arrays and scalars recognised.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Nil,
    Bool(bool),
    /// Any integer that fits an `i64`.
    Int(i64),
    /// Only integers above `i64::MAX`.
    UInt(u64),
    /// msgpack float32 and float64 both decode to `f64`; encoded as float64 (like Python).
    Float(f64),
    Str(String),
    Bin(Vec<u8>),
    Array(Vec<Value>),
    /// Map with string keys, insertion order preserved (bin keys holding UTF-8 are accepted).
    Map(Vec<(String, Value)>),
    NdArray(NdArray),
    NpScalar(NpScalar),
}

impl Value {
    /// Short description used in error messages, e.g. `ndarray <f4 [3, 224, 224]`.
    pub fn describe(&self) -> String {
        match self {
            Value::Nil => "nil".into(),
            Value::Bool(_) => "bool".into(),
            Value::Int(_) | Value::UInt(_) => "int".into(),
            Value::Float(_) => "float".into(),
            Value::Str(_) => "string".into(),
            Value::Bin(b) => format!("bytes ({} B)", b.len()),
            Value::Array(a) => format!("list of {}", a.len()),
            Value::Map(m) => format!("map of {} keys", m.len()),
            Value::NdArray(a) => format!("ndarray {} {:?}", a.dtype, a.shape),
            Value::NpScalar(s) => format!("numpy scalar {}", s.dtype),
        }
    }

    /// Look a key up in a `Value::Map` (exact match).
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Map(m) => m.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    /// Build a map from `(key, value)` pairs.
    pub fn map<K: Into<String>>(entries: impl IntoIterator<Item = (K, Value)>) -> Value {
        Value::Map(entries.into_iter().map(|(k, v)| (k.into(), v)).collect())
    }
}

impl From<&str> for Value {
    fn from(s: &str) -> Self {
        Value::Str(s.to_string())
    }
}
impl From<String> for Value {
    fn from(s: String) -> Self {
        Value::Str(s)
    }
}
impl From<f64> for Value {
    fn from(x: f64) -> Self {
        Value::Float(x)
    }
}
impl From<i64> for Value {
    fn from(x: i64) -> Self {
        Value::Int(x)
    }
}
impl From<usize> for Value {
    fn from(x: usize) -> Self {
        i64::try_from(x)
            .map(Value::Int)
            .unwrap_or(Value::UInt(x as u64))
    }
}
impl From<bool> for Value {
    fn from(x: bool) -> Self {
        Value::Bool(x)
    }
}
impl From<NdArray> for Value {
    fn from(a: NdArray) -> Self {
        Value::NdArray(a)
    }
}

/// numpy dtype kind (the letter in `<f4`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DKind {
    Bool,
    Int,
    UInt,
    Float,
    /// `U`: fixed-width UCS-4 string, `size` = characters × 4.
    Unicode,
    /// `S`: fixed-width byte string.
    Bytes,
}

/// A numpy dtype as written by `ndarray.dtype.str` (`<f4`, `|u1`, `>i8`, `<U5`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DType {
    pub kind: DKind,
    /// Item size in bytes.
    pub size: usize,
    pub big_endian: bool,
}

impl DType {
    pub const BOOL: DType = DType {
        kind: DKind::Bool,
        size: 1,
        big_endian: false,
    };
    pub const U8: DType = DType {
        kind: DKind::UInt,
        size: 1,
        big_endian: false,
    };
    pub const I64: DType = DType {
        kind: DKind::Int,
        size: 8,
        big_endian: false,
    };
    pub const F32: DType = DType {
        kind: DKind::Float,
        size: 4,
        big_endian: false,
    };
    pub const F64: DType = DType {
        kind: DKind::Float,
        size: 8,
        big_endian: false,
    };

    /// Parse a numpy dtype string. Returns `None` for anything the codec does not support
    /// (object, void, complex, datetime, ...).
    pub fn parse(s: &str) -> Option<DType> {
        let b = s.as_bytes();
        let (big_endian, rest) = match b.first()? {
            b'<' | b'|' | b'=' => (false, &s[1..]),
            b'>' => (true, &s[1..]),
            _ => (false, s),
        };
        let mut chars = rest.chars();
        let kind = match chars.next()? {
            'b' => DKind::Bool,
            'i' => DKind::Int,
            'u' => DKind::UInt,
            'f' => DKind::Float,
            'U' => DKind::Unicode,
            'S' => DKind::Bytes,
            _ => return None,
        };
        let digits = chars.as_str();
        if digits.is_empty() || digits.len() > 9 || !digits.bytes().all(|c| c.is_ascii_digit()) {
            return None;
        }
        let n: usize = digits.parse().ok()?;
        let size = match kind {
            DKind::Bool if n == 1 => 1,
            DKind::Int | DKind::UInt if matches!(n, 1 | 2 | 4 | 8) => n,
            DKind::Float if matches!(n, 2 | 4 | 8) => n,
            DKind::Unicode if n > 0 => n.checked_mul(4)?,
            DKind::Bytes if n > 0 => n,
            _ => return None,
        };
        Some(DType {
            kind,
            size,
            big_endian,
        })
    }

    /// numpy-style name for messages: `float32`, `uint8`, `bool`, `<U5`.
    pub fn name(&self) -> String {
        match self.kind {
            DKind::Bool => "bool".into(),
            DKind::Int => format!("int{}", self.size * 8),
            DKind::UInt => format!("uint{}", self.size * 8),
            DKind::Float => format!("float{}", self.size * 8),
            DKind::Unicode | DKind::Bytes => self.to_string(),
        }
    }
}

impl fmt::Display for DType {
    /// Same text as numpy's `dtype.str`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (letter, n) = match self.kind {
            DKind::Bool => ('b', self.size),
            DKind::Int => ('i', self.size),
            DKind::UInt => ('u', self.size),
            DKind::Float => ('f', self.size),
            DKind::Unicode => ('U', self.size / 4),
            DKind::Bytes => ('S', self.size),
        };
        let order = if self.size == 1 || self.kind == DKind::Bytes {
            '|'
        } else if self.big_endian {
            '>'
        } else {
            '<'
        };
        write!(f, "{order}{letter}{n}")
    }
}

/// A numpy array: raw bytes in the dtype's declared byte order, C-contiguous.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub dtype: DType,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

impl NdArray {
    /// Build an array, checking that `data` has exactly `prod(shape) * itemsize` bytes.
    pub fn new(dtype: DType, shape: Vec<usize>, data: Vec<u8>) -> Result<NdArray, String> {
        let want = shape
            .iter()
            .try_fold(dtype.size, |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| format!("ndarray shape {shape:?} overflows"))?;
        if want != data.len() {
            return Err(format!(
                "ndarray {dtype} {shape:?} needs {want} data bytes, got {}",
                data.len()
            ));
        }
        Ok(NdArray { dtype, shape, data })
    }

    /// Little-endian float32 array (what replies use for `actions`).
    pub fn from_f32(shape: Vec<usize>, values: &[f32]) -> Result<NdArray, String> {
        let data = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        NdArray::new(DType::F32, shape, data)
    }

    /// uint8 array.
    pub fn from_u8(shape: Vec<usize>, values: Vec<u8>) -> Result<NdArray, String> {
        NdArray::new(DType::U8, shape, values)
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn item(&self, i: usize) -> [u8; 8] {
        let n = self.dtype.size;
        let raw = &self.data[i * n..(i + 1) * n];
        let mut le = [0u8; 8];
        for (k, byte) in raw.iter().enumerate() {
            let dst = if self.dtype.big_endian { n - 1 - k } else { k };
            le[dst] = *byte;
        }
        le
    }

    /// Convert a numeric (bool/int/uint/float) array to `f64`s. `None` for string dtypes.
    pub fn to_f64_vec(&self) -> Option<Vec<f64>> {
        let d = self.dtype;
        let conv: fn([u8; 8], usize) -> f64 = match d.kind {
            DKind::Bool => |b, _| if b[0] != 0 { 1.0 } else { 0.0 },
            DKind::UInt => |b, _| u64::from_le_bytes(b) as f64,
            DKind::Int => |b, n| {
                // sign-extend from n bytes
                let shift = 64 - 8 * n as u32;
                ((i64::from_le_bytes(b) << shift) >> shift) as f64
            },
            DKind::Float => |b, n| match n {
                2 => f16_to_f32(u16::from_le_bytes([b[0], b[1]])) as f64,
                4 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                _ => f64::from_le_bytes(b),
            },
            DKind::Unicode | DKind::Bytes => return None,
        };
        Some(
            (0..self.len())
                .map(|i| conv(self.item(i), d.size))
                .collect(),
        )
    }

    /// Convert a numeric array to `f32`s. `None` for string dtypes.
    pub fn to_f32_vec(&self) -> Option<Vec<f32>> {
        if self.dtype == DType::F32 {
            return Some(
                self.data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            );
        }
        self.to_f64_vec()
            .map(|v| v.into_iter().map(|x| x as f32).collect())
    }

    /// The text of a 0-d (or 1-element) `U`/`S` array, e.g. `np.array("pick up")`.
    pub fn to_string_scalar(&self) -> Option<String> {
        if self.len() != 1 {
            return None;
        }
        match self.dtype.kind {
            DKind::Unicode => {
                let mut s = String::new();
                for c in self.data.chunks_exact(4) {
                    let cp = if self.dtype.big_endian {
                        u32::from_be_bytes([c[0], c[1], c[2], c[3]])
                    } else {
                        u32::from_le_bytes([c[0], c[1], c[2], c[3]])
                    };
                    if cp == 0 {
                        break; // numpy pads with NULs
                    }
                    s.push(char::from_u32(cp)?);
                }
                Some(s)
            }
            DKind::Bytes => {
                let end = self
                    .data
                    .iter()
                    .position(|&b| b == 0)
                    .unwrap_or(self.data.len());
                String::from_utf8(self.data[..end].to_vec()).ok()
            }
            _ => None,
        }
    }
}

/// A numpy scalar (`np.float32(1.5)`), `value` is the Python `item()`.
#[derive(Debug, Clone, PartialEq)]
pub struct NpScalar {
    pub dtype: DType,
    pub value: Box<Value>,
}

fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) & 1) as u32;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = if exp == 0 {
        if frac == 0 {
            sign << 31
        } else {
            // subnormal: value = frac * 2^-24
            let v = frac as f32 * (1.0 / 16_777_216.0);
            return if sign == 1 { -v } else { v };
        }
    } else if exp == 31 {
        (sign << 31) | 0x7f80_0000 | (frac << 13)
    } else {
        (sign << 31) | ((exp + 112) << 23) | (frac << 13)
    };
    f32::from_bits(bits)
}

// ---------------------------------------------------------------------------
// Decoding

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
    DType::parse(&s).ok_or_else(|| DecodeError::NdArray(format!("unsupported dtype '{s}'")))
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

// ---------------------------------------------------------------------------
// Encoding

/// A value that msgpack cannot represent (a length above `u32::MAX`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot encode msgpack: {0}")]
pub struct EncodeError(pub String);

/// Encode a value the way `openpi_client.msgpack_numpy.packb` would.
pub fn encode(v: &Value) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::new();
    write_value(&mut out, v)?;
    Ok(out)
}

fn len32(n: usize) -> Result<u32, EncodeError> {
    u32::try_from(n).map_err(|_| EncodeError(format!("length {n} exceeds the msgpack limit")))
}

// Writes to a Vec<u8> cannot fail; only lengths can.
fn write_value(out: &mut Vec<u8>, v: &Value) -> Result<(), EncodeError> {
    match v {
        Value::Nil => {
            let _ = enc::write_nil(out);
        }
        Value::Bool(b) => {
            let _ = enc::write_bool(out, *b);
        }
        Value::Int(i) => {
            let _ = enc::write_sint(out, *i);
        }
        Value::UInt(u) => {
            let _ = enc::write_uint(out, *u);
        }
        Value::Float(f) => {
            let _ = enc::write_f64(out, *f);
        }
        Value::Str(s) => {
            len32(s.len())?;
            let _ = enc::write_str(out, s);
        }
        Value::Bin(b) => {
            len32(b.len())?;
            let _ = enc::write_bin(out, b);
        }
        Value::Array(a) => {
            let _ = enc::write_array_len(out, len32(a.len())?);
            for x in a {
                write_value(out, x)?;
            }
        }
        Value::Map(m) => {
            let _ = enc::write_map_len(out, len32(m.len())?);
            for (k, x) in m {
                len32(k.len())?;
                let _ = enc::write_str(out, k);
                write_value(out, x)?;
            }
        }
        Value::NdArray(a) => {
            len32(a.data.len())?;
            let _ = enc::write_map_len(out, 4);
            let _ = enc::write_bin(out, b"__ndarray__");
            let _ = enc::write_bool(out, true);
            let _ = enc::write_bin(out, b"data");
            let _ = enc::write_bin(out, &a.data);
            let _ = enc::write_bin(out, b"dtype");
            let _ = enc::write_str(out, &a.dtype.to_string());
            let _ = enc::write_bin(out, b"shape");
            let _ = enc::write_array_len(out, len32(a.shape.len())?);
            for &d in &a.shape {
                let _ = enc::write_uint(out, d as u64);
            }
        }
        Value::NpScalar(s) => {
            let _ = enc::write_map_len(out, 3);
            let _ = enc::write_bin(out, b"__npgeneric__");
            let _ = enc::write_bool(out, true);
            let _ = enc::write_bin(out, b"data");
            write_value(out, &s.value)?;
            let _ = enc::write_bin(out, b"dtype");
            let _ = enc::write_str(out, &s.dtype.to_string());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dtype_strings_roundtrip() {
        for s in [
            "|b1", "|u1", "|i1", "<u2", "<i4", "<i8", "<f2", "<f4", "<f8", ">f4", "<U5", "|S3",
        ] {
            let d = DType::parse(s).unwrap_or_else(|| panic!("parse {s}"));
            assert_eq!(d.to_string(), s);
        }
        for s in ["", "<", "<f3", "|O8", "<c8", "<V4", "<f", "<fx", "<M8"] {
            assert!(DType::parse(s).is_none(), "{s} should be rejected");
        }
    }

    #[test]
    fn f16_conversion() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3800), 0.5);
        assert!(f16_to_f32(0x7e00).is_nan());
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
    }

    #[test]
    fn hostile_lengths_are_errors_not_allocations() {
        // array32 claiming 4 billion elements, 5 bytes total
        assert!(matches!(
            decode(&[0xdd, 0xff, 0xff, 0xff, 0xff]),
            Err(DecodeError::Truncated { .. })
        ));
        // bin32 claiming 4 GiB
        assert!(matches!(
            decode(&[0xc6, 0xff, 0xff, 0xff, 0xff]),
            Err(DecodeError::Truncated { .. })
        ));
        // deep nesting
        let deep = vec![0x91u8; 10_000];
        assert!(matches!(decode(&deep), Err(DecodeError::TooDeep { .. })));
        assert!(matches!(decode(&[0xc1]), Err(DecodeError::Invalid { .. })));
        assert!(matches!(
            decode(&[0xc0, 0xc0]),
            Err(DecodeError::Trailing { .. })
        ));
        assert!(matches!(decode(&[]), Err(DecodeError::Truncated { .. })));
    }

    #[test]
    fn ndarray_size_mismatch_is_rejected() {
        let mut v = encode(&Value::NdArray(
            NdArray::from_f32(vec![2], &[1.0, 2.0]).unwrap(),
        ))
        .unwrap();
        // shape [2] -> [3]: last byte is the dim
        *v.last_mut().unwrap() = 3;
        let err = decode(&v).unwrap_err();
        assert!(
            err.to_string().contains("needs 12 data bytes, got 8"),
            "{err}"
        );
    }

    #[test]
    fn encode_decode_roundtrip() {
        let v = Value::map([
            ("a", Value::Int(-5)),
            ("b", Value::UInt(u64::MAX)),
            ("c", Value::Float(1.5)),
            (
                "d",
                Value::Array(vec![Value::Nil, Value::Bool(false), Value::Bin(vec![1, 2])]),
            ),
            (
                "e",
                Value::NdArray(NdArray::from_u8(vec![1, 2], vec![7, 8]).unwrap()),
            ),
            (
                "f",
                Value::NpScalar(NpScalar {
                    dtype: DType::F32,
                    value: Box::new(Value::Float(0.5)),
                }),
            ),
        ]);
        assert_eq!(decode(&encode(&v).unwrap()).unwrap(), v);
    }
}
