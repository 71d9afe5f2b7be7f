//! A decoded observation and typed accessors whose errors are one-line reasons
//! suitable for sending back to the client.
//!
//! Key lookup accepts the checkpoint's lerobot feature names
//! (`observation.images.base`, `observation.state`), the same with `/` for `.`
//! (`observation/images/base`, openpi style), nested maps
//! (`{"observation": {"state": ...}}`) and plain keys such as `prompt`.

use crate::codec::{self, DKind, DecodeError, NdArray, Value};

/// Why an observation does not fit what the policy needs. Always one line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObservationError {
    #[error("{0}")]
    Decode(#[from] DecodeError),
    #[error("observation must be a msgpack map, got {0}")]
    NotAMap(String),
    #[error("missing observation key '{key}' (got: {available})")]
    Missing { key: String, available: String },
    #[error("'{key}': expected {expected}, got {got}")]
    WrongType {
        key: String,
        expected: String,
        got: String,
    },
    #[error("'{key}': expected shape {expected}, got {got:?}")]
    WrongShape {
        key: String,
        expected: String,
        got: Vec<usize>,
    },
    #[error("'{key}': non-finite value ({value}) at flat index {index}")]
    NonFinite {
        key: String,
        index: usize,
        value: f64,
    },
    #[error("'{key}': {detail}")]
    OutOfRange { key: String, detail: String },
}

/// An RGB image, HWC order, values in `[0, 1]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub height: usize,
    pub width: usize,
    /// `height * width * 3` values, row-major HWC, in `[0, 1]`.
    pub data: Vec<f32>,
    /// The layout the client sent.
    pub source_layout: ImageLayout,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageLayout {
    Hwc,
    Chw,
}

/// The observation map a client sent.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WireObservation {
    entries: Vec<(String, Value)>,
}

fn normalize(k: &str) -> String {
    k.replace('/', ".")
}

fn find<'a>(entries: &'a [(String, Value)], name: &str) -> Option<&'a Value> {
    for (k, v) in entries {
        let nk = normalize(k);
        if nk == name {
            return Some(v);
        }
        if let (Some(rest), Value::Map(child)) = (name.strip_prefix(nk.as_str()), v) {
            if let Some(rest) = rest.strip_prefix('.') {
                if let Some(found) = find(child, rest) {
                    return Some(found);
                }
            }
        }
    }
    None
}

impl WireObservation {
    /// Empty observation (for building one in tests or clients).
    pub fn new() -> Self {
        Self::default()
    }

    /// Decode a msgpack frame as sent by `WebsocketClientPolicy.infer`.
    pub fn decode(bytes: &[u8]) -> Result<Self, ObservationError> {
        Self::from_value(codec::decode(bytes)?)
    }

    pub fn from_value(v: Value) -> Result<Self, ObservationError> {
        match v {
            Value::Map(entries) => Ok(WireObservation { entries }),
            other => Err(ObservationError::NotAMap(other.describe())),
        }
    }

    /// Builder: add or replace a top-level entry.
    pub fn with(mut self, key: impl Into<String>, value: impl Into<Value>) -> Self {
        self.insert(key, value);
        self
    }

    pub fn insert(&mut self, key: impl Into<String>, value: impl Into<Value>) {
        let key = key.into();
        let value = value.into();
        match self.entries.iter_mut().find(|(k, _)| *k == key) {
            Some(slot) => slot.1 = value,
            None => self.entries.push((key, value)),
        }
    }

    /// Encode back to msgpack (what a client would send).
    pub fn encode(&self) -> Vec<u8> {
        // Only lengths > u32::MAX can fail, which a decoded observation cannot have.
        codec::encode(&Value::Map(self.entries.clone())).unwrap_or_default()
    }

    /// Top-level entries, as sent.
    pub fn entries(&self) -> &[(String, Value)] {
        &self.entries
    }

    /// Top-level keys, as sent.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|(k, _)| k.as_str())
    }

    /// Look a feature up: exact key first, then `/`≡`.` and nested maps.
    pub fn get(&self, name: &str) -> Option<&Value> {
        if let Some((_, v)) = self.entries.iter().find(|(k, _)| k == name) {
            return Some(v);
        }
        find(&self.entries, &normalize(name))
    }

    pub fn contains(&self, name: &str) -> bool {
        self.get(name).is_some()
    }

    /// Like [`get`](Self::get) but a missing key is an error listing the keys that were sent.
    pub fn require(&self, name: &str) -> Result<&Value, ObservationError> {
        self.get(name).ok_or_else(|| {
            // The peer's keys, escaped: the reason sent back is one line.
            let available: Vec<String> = self.keys().take(32).map(codec::escape_controls).collect();
            ObservationError::Missing {
                key: name.to_string(),
                available: available.join(", "),
            }
        })
    }

    fn wrong_type(name: &str, expected: &str, v: &Value) -> ObservationError {
        ObservationError::WrongType {
            key: name.into(),
            expected: expected.into(),
            got: v.describe(),
        }
    }

    fn check_finite(name: &str, v: &[f32]) -> Result<(), ObservationError> {
        match v.iter().position(|x| !x.is_finite()) {
            Some(index) => Err(ObservationError::NonFinite {
                key: name.into(),
                index,
                value: v[index] as f64,
            }),
            None => Ok(()),
        }
    }

    /// A numeric array of any dtype (or a list of numbers) as finite `f32`s with its shape.
    pub fn f32_array(&self, name: &str) -> Result<(Vec<f32>, Vec<usize>), ObservationError> {
        let v = self.require(name)?;
        let expected = "a numeric array";
        let (data, shape) = match v {
            Value::NdArray(a) => (
                a.to_f32_vec()
                    .ok_or_else(|| Self::wrong_type(name, expected, v))?,
                a.shape.clone(),
            ),
            Value::Array(items) => {
                let data = items
                    .iter()
                    .map(|x| match x {
                        Value::Int(i) => Some(*i as f32),
                        Value::UInt(u) => Some(*u as f32),
                        Value::Float(f) => Some(*f as f32),
                        _ => None,
                    })
                    .collect::<Option<Vec<f32>>>()
                    .ok_or_else(|| Self::wrong_type(name, "a list of numbers", v))?;
                let n = data.len();
                (data, vec![n])
            }
            _ => return Err(Self::wrong_type(name, expected, v)),
        };
        Self::check_finite(name, &data)?;
        Ok((data, shape))
    }

    /// A 1-D vector (shape `[N]` or `[1, N]`) of finite values, e.g. `observation.state`.
    pub fn f32_vector(&self, name: &str) -> Result<Vec<f32>, ObservationError> {
        let (data, shape) = self.f32_array(name)?;
        match shape.as_slice() {
            [_] | [1, _] => Ok(data),
            _ => Err(ObservationError::WrongShape {
                key: name.into(),
                expected: "[N] or [1, N]".into(),
                got: shape,
            }),
        }
    }

    /// [`f32_vector`](Self::f32_vector) with an exact length.
    pub fn f32_vector_len(&self, name: &str, len: usize) -> Result<Vec<f32>, ObservationError> {
        let v = self.f32_vector(name)?;
        if v.len() != len {
            return Err(ObservationError::WrongShape {
                key: name.into(),
                expected: format!("[{len}]"),
                got: vec![v.len()],
            });
        }
        Ok(v)
    }

    /// An RGB image: uint8 (0..255) or float (in `[0, 1]`), `H×W×3` or `3×H×W`,
    /// optionally with a leading batch dimension of 1. Returned as HWC in `[0, 1]`.
    pub fn image(&self, name: &str) -> Result<Image, ObservationError> {
        let v = self.require(name)?;
        let expected = "an image array (uint8 or float in [0,1])";
        let a: &NdArray = match v {
            Value::NdArray(a) => a,
            _ => return Err(Self::wrong_type(name, expected, v)),
        };
        let dims: &[usize] = match a.shape.as_slice() {
            [1, rest @ ..] if rest.len() == 3 => rest,
            s => s,
        };
        let bad_shape = || ObservationError::WrongShape {
            key: name.into(),
            expected: "HxWx3 or 3xHxW".into(),
            got: a.shape.clone(),
        };
        let (h, w, layout) = match *dims {
            [h, w, 3] if h > 0 && w > 0 => (h, w, ImageLayout::Hwc),
            [3, h, w] if h > 0 && w > 0 => (h, w, ImageLayout::Chw),
            _ => return Err(bad_shape()),
        };
        let src: Vec<f32> = match a.dtype.kind {
            DKind::UInt if a.dtype.size == 1 => a.data.iter().map(|&b| b as f32 / 255.0).collect(),
            DKind::Float => {
                let f = a
                    .to_f32_vec()
                    .ok_or_else(|| Self::wrong_type(name, expected, v))?;
                Self::check_finite(name, &f)?;
                if let Some(x) = f.iter().find(|x| !(-1e-3..=1.0 + 1e-3).contains(*x)) {
                    return Err(ObservationError::OutOfRange {
                        key: name.into(),
                        detail: format!("float image values must be in [0, 1], found {x}"),
                    });
                }
                f.into_iter().map(|x| x.clamp(0.0, 1.0)).collect()
            }
            _ => return Err(Self::wrong_type(name, expected, v)),
        };
        let data = match layout {
            ImageLayout::Hwc => src,
            ImageLayout::Chw => {
                let mut out = vec![0f32; h * w * 3];
                for c in 0..3 {
                    for p in 0..h * w {
                        out[p * 3 + c] = src[c * h * w + p];
                    }
                }
                out
            }
        };
        Ok(Image {
            height: h,
            width: w,
            data,
            source_layout: layout,
        })
    }

    /// [`image`](Self::image) with an exact size.
    pub fn image_sized(
        &self,
        name: &str,
        height: usize,
        width: usize,
    ) -> Result<Image, ObservationError> {
        let img = self.image(name)?;
        if (img.height, img.width) != (height, width) {
            return Err(ObservationError::WrongShape {
                key: name.into(),
                expected: format!("{height}x{width}x3 (or 3x{height}x{width})"),
                got: match img.source_layout {
                    ImageLayout::Hwc => vec![img.height, img.width, 3],
                    ImageLayout::Chw => vec![3, img.height, img.width],
                },
            });
        }
        Ok(img)
    }

    /// A string: msgpack str, UTF-8 bytes, a numpy `str_` scalar or a 0-d `U`/`S` array.
    pub fn string(&self, name: &str) -> Result<String, ObservationError> {
        let v = self.require(name)?;
        Self::as_string(v).ok_or_else(|| Self::wrong_type(name, "a string", v))
    }

    /// Like [`string`](Self::string) but an absent key is `Ok(None)`.
    pub fn string_opt(&self, name: &str) -> Result<Option<String>, ObservationError> {
        match self.get(name) {
            None | Some(Value::Nil) => Ok(None),
            Some(v) => Self::as_string(v)
                .map(Some)
                .ok_or_else(|| Self::wrong_type(name, "a string", v)),
        }
    }

    fn as_string(v: &Value) -> Option<String> {
        match v {
            Value::Str(s) => Some(s.clone()),
            Value::Bin(b) => String::from_utf8(b.clone()).ok(),
            Value::NpScalar(s) => Self::as_string(&s.value),
            Value::NdArray(a) => a.to_string_scalar(),
            _ => None,
        }
    }

    /// A finite number: msgpack int/float, numpy scalar or a 1-element array.
    pub fn f64_scalar(&self, name: &str) -> Result<f64, ObservationError> {
        let v = self.require(name)?;
        let x = match v {
            Value::Int(i) => *i as f64,
            Value::UInt(u) => *u as f64,
            Value::Float(f) => *f,
            Value::Bool(b) => *b as u8 as f64,
            Value::NpScalar(s) => match &*s.value {
                Value::Int(i) => *i as f64,
                Value::UInt(u) => *u as f64,
                Value::Float(f) => *f,
                Value::Bool(b) => *b as u8 as f64,
                _ => return Err(Self::wrong_type(name, "a number", v)),
            },
            Value::NdArray(a) if a.len() == 1 => match a.to_f64_vec() {
                Some(x) => x[0],
                None => return Err(Self::wrong_type(name, "a number", v)),
            },
            _ => return Err(Self::wrong_type(name, "a number", v)),
        };
        if !x.is_finite() {
            return Err(ObservationError::NonFinite {
                key: name.into(),
                index: 0,
                value: x,
            });
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::DType;

    fn obs() -> WireObservation {
        WireObservation::new()
            .with(
                "observation/state",
                NdArray::from_f32(vec![3], &[1.0, 2.0, 3.0]).unwrap(),
            )
            .with(
                "observation",
                Value::map([(
                    "images",
                    Value::map([(
                        "wrist",
                        NdArray::from_u8(vec![1, 2, 3], vec![0, 51, 255, 0, 0, 0])
                            .unwrap()
                            .into(),
                    )]),
                )]),
            )
            .with("prompt", "hello")
    }

    #[test]
    fn lookup_accepts_lerobot_openpi_and_nested_names() {
        let o = obs();
        assert_eq!(
            o.f32_vector("observation.state").unwrap(),
            vec![1.0, 2.0, 3.0]
        );
        assert_eq!(
            o.f32_vector("observation/state").unwrap(),
            vec![1.0, 2.0, 3.0]
        );
        let img = o.image("observation.images.wrist").unwrap();
        assert_eq!((img.height, img.width), (1, 2));
        assert_eq!(img.data[1], 0.2);
        assert_eq!(o.string("prompt").unwrap(), "hello");
        let e = o
            .require("observation.images.base")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "missing observation key 'observation.images.base' (got: observation/state, observation, prompt)");
    }

    #[test]
    fn chw_is_transposed_to_hwc() {
        // 3x1x2 CHW: R=[1,2] G=[3,4] B=[5,6]
        let o = WireObservation::new().with(
            "im",
            NdArray::from_u8(vec![3, 1, 2], vec![1, 2, 3, 4, 5, 6]).unwrap(),
        );
        let img = o.image("im").unwrap();
        assert_eq!(img.source_layout, ImageLayout::Chw);
        let px: Vec<u8> = img.data.iter().map(|x| (x * 255.0).round() as u8).collect();
        assert_eq!(px, vec![1, 3, 5, 2, 4, 6]);
    }

    #[test]
    fn errors_are_one_line_and_specific() {
        let o = WireObservation::new()
            .with("nan", NdArray::from_f32(vec![2], &[0.0, f32::NAN]).unwrap())
            .with("im", NdArray::from_u8(vec![4, 4], vec![0; 16]).unwrap())
            .with(
                "fim",
                NdArray::from_f32(vec![1, 1, 3], &[0.0, 2.0, 0.5]).unwrap(),
            )
            .with(
                "i64",
                NdArray::new(DType::I64, vec![1], (-3i64).to_le_bytes().to_vec()).unwrap(),
            );
        assert_eq!(
            o.f32_vector("nan").unwrap_err().to_string(),
            "'nan': non-finite value (NaN) at flat index 1"
        );
        assert_eq!(
            o.image("im").unwrap_err().to_string(),
            "'im': expected shape HxWx3 or 3xHxW, got [4, 4]"
        );
        assert!(o
            .image("fim")
            .unwrap_err()
            .to_string()
            .contains("must be in [0, 1], found 2"));
        assert_eq!(
            o.string("i64").unwrap_err().to_string(),
            "'i64': expected a string, got ndarray <i8 [1]"
        );
        assert_eq!(o.f32_vector("i64").unwrap(), vec![-3.0]);
        assert_eq!(
            o.f32_vector_len("i64", 2).unwrap_err().to_string(),
            "'i64': expected shape [2], got [1]"
        );
    }
}
