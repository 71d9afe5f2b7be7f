//! The raw-model-inputs file of `vla infer --inputs`: a safetensors file with `image0…imageN`
//! f32 (1,3,H,W) in [-1, 1], `image_mask0…` u8 (1,), `tokens` i64 (1,T), `token_mask` u8 (1,T)
//! and optionally `noise` f32 (1, chunk, max_action_dim).

use std::path::Path;

use candle_core::{Device, Tensor};
use safetensors::{Dtype, SafeTensors};

use crate::error::{PolicyError, Result};
use crate::prefix::PrefixInputs;

#[derive(Debug, Clone)]
pub struct RawInputs {
    pub prefix: PrefixInputs,
    pub noise: Option<Tensor>,
}

/// A safetensors file of model inputs, read with errors that name the file and the tensor:
/// every family's raw-inputs file goes through it.
pub struct TensorFile<'a> {
    path: &'a Path,
    st: SafeTensors<'a>,
}

/// Reads `path` whole, for [`TensorFile::parse`].
pub fn read_input_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| PolicyError::InputFile {
        path: path.to_path_buf(),
        reason: format!("cannot read: {e}"),
    })
}

impl<'a> TensorFile<'a> {
    /// `data` is the file's bytes ([`read_input_file`]).
    pub fn parse(path: &'a Path, data: &'a [u8]) -> Result<Self> {
        let st = SafeTensors::deserialize(data).map_err(|e| PolicyError::InputFile {
            path: path.to_path_buf(),
            reason: format!("not a valid safetensors file ({e})"),
        })?;
        Ok(Self { path, st })
    }

    pub fn has(&self, key: &str) -> bool {
        self.st.names().contains(&key)
    }

    pub fn error(&self, reason: String) -> PolicyError {
        PolicyError::InputFile {
            path: self.path.to_path_buf(),
            reason,
        }
    }

    fn bytes(
        &self,
        key: &str,
        dtype: Dtype,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, &[u8])> {
        let view = self
            .st
            .tensor(key)
            .map_err(|_| self.error(format!("missing tensor `{key}`")))?;
        if view.dtype() != dtype {
            return Err(self.error(format!(
                "tensor `{key}` has dtype {:?}, expected {dtype:?}",
                view.dtype()
            )));
        }
        if let Some(shape) = shape {
            if view.shape() != shape {
                return Err(self.error(format!(
                    "tensor `{key}` has shape {:?}, expected {shape:?}",
                    view.shape()
                )));
            }
        }
        Ok((view.shape().to_vec(), view.data()))
    }

    /// A finite f32 tensor's shape and values (`shape`, when given, is required).
    pub fn f32s(&self, key: &str, shape: Option<&[usize]>) -> Result<(Vec<usize>, Vec<f32>)> {
        let (shape, bytes) = self.bytes(key, Dtype::F32, shape)?;
        let values: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(self.error(format!(
                "tensor `{key}` holds a non-finite value at flat index {i}"
            )));
        }
        Ok((shape, values))
    }

    /// A finite f32 tensor of any shape on `device`, `None` when the file has no `key`.
    pub fn optional_f32_tensor(&self, key: &str, device: &Device) -> Result<Option<Tensor>> {
        if !self.has(key) {
            return Ok(None);
        }
        let (shape, values) = self.f32s(key, None)?;
        Ok(Some(Tensor::from_vec(values, shape, device)?))
    }

    /// An i64 tensor's shape and values.
    pub fn i64s(&self, key: &str, shape: Option<&[usize]>) -> Result<(Vec<usize>, Vec<i64>)> {
        let (shape, bytes) = self.bytes(key, Dtype::I64, shape)?;
        let values = bytes
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
            .collect();
        Ok((shape, values))
    }

    /// A u8 tensor of 0/1 values.
    pub fn mask(&self, key: &str, shape: Option<&[usize]>) -> Result<Vec<bool>> {
        let (_, bytes) = self.bytes(key, Dtype::U8, shape)?;
        bytes
            .iter()
            .map(|&b| match b {
                0 => Ok(false),
                1 => Ok(true),
                other => Err(self.error(format!("tensor `{key}` must hold 0 or 1, found {other}"))),
            })
            .collect()
    }
}

impl RawInputs {
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let data = read_input_file(path)?;
        let file = TensorFile::parse(path, &data)?;

        let mut images = Vec::new();
        let mut image_masks = Vec::new();
        while file.has(&format!("image{}", images.len())) {
            let i = images.len();
            let (shape, values) = file.f32s(&format!("image{i}"), None)?;
            match shape.as_slice() {
                [1, 3, h, w] => images.push(Tensor::from_vec(values, (3, *h, *w), device)?),
                _ => {
                    return Err(file.error(format!(
                        "tensor `image{i}` has shape {shape:?}, expected [1, 3, H, W]"
                    )))
                }
            }
            image_masks.push(file.mask(&format!("image_mask{i}"), Some(&[1]))?[0]);
        }
        if images.is_empty() {
            return Err(file.error("no `image0` tensor".into()));
        }
        let (token_shape, tokens) = file.i64s("tokens", None)?;
        if token_shape.len() != 2 || token_shape[0] != 1 {
            return Err(file.error(format!(
                "tensor `tokens` has shape {token_shape:?}, expected [1, T]"
            )));
        }
        let token_mask = file.mask("token_mask", Some(&token_shape))?;
        let noise = file.optional_f32_tensor("noise", device)?;
        Ok(Self {
            prefix: PrefixInputs {
                images,
                image_masks,
                tokens,
                token_mask,
            },
            noise,
        })
    }
}
