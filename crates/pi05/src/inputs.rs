//! The raw-model-inputs file of `vla infer --inputs`: a safetensors file with `image0…imageN`
//! f32 (1,3,H,W) in [-1, 1], `image_mask0…` u8 (1,), `tokens` i64 (1,T), `token_mask` u8 (1,T)
//! and optionally `noise` f32 (1, chunk, max_action_dim).

use std::path::Path;

use candle_core::{Device, Tensor};
use vla_core::tensor_file::{read_input_file, TensorFile};
use vla_core::Result;

use crate::prefix::PrefixInputs;

#[derive(Debug, Clone)]
pub struct RawInputs {
    pub prefix: PrefixInputs,
    pub noise: Option<Tensor>,
}

impl RawInputs {
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let data = read_input_file(path)?;
        Self::read(&TensorFile::parse(path, &data)?, device)
    }

    /// The prefix's tensors and the noise from a parsed file (π0 reads its `state` beside
    /// them from the same file).
    pub fn read(file: &TensorFile, device: &Device) -> Result<Self> {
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
