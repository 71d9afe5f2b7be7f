//! Safetensors files of model inputs (`vla infer --inputs`), read with errors that name the
//! file and the tensor: every family's raw-inputs file goes through [`TensorFile`].

use std::path::Path;

use candle_core::{Device, Tensor};
use safetensors::{Dtype, SafeTensors};

use crate::error::{PolicyError, Result};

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
