//! The values the codec works with: msgpack values plus numpy arrays and
//! scalars, and numpy dtypes.

use std::fmt;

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

pub(super) fn f16_to_f32(h: u16) -> f32 {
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
