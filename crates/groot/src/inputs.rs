//! The raw-model-inputs file of `vla infer --inputs` / `vla bench` for GR00T: a safetensors
//! file with lerobot's processor outputs — `input_ids` i64 (1, T), `pixel_values` f32
//! (cameras, 3, S, S), `state` f32 (1, 1, max_state_dim), `embodiment_id` i64 (1,) — and
//! optionally `noise` f32 (B, horizon, action_dim). The fixtures' reference files are such files.

use std::path::Path;

use candle_core::{Device, Tensor};
use vla_core::{read_input_file, Result, TensorFile};

use crate::model::GrootInputs;

/// One observation as the model takes it, and the noise the file fixes (if any).
#[derive(Debug, Clone)]
pub struct GrootRawInputs {
    pub inputs: GrootInputs,
    pub noise: Option<Tensor>,
}

impl GrootRawInputs {
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let data = read_input_file(path)?;
        let file = TensorFile::parse(path, &data)?;
        let (id_shape, ids) = file.i64s("input_ids", None)?;
        if !matches!(id_shape.as_slice(), [1, _]) {
            return Err(file.error(format!(
                "tensor `input_ids` has shape {id_shape:?}, expected [1, T]"
            )));
        }
        let input_ids = ids
            .iter()
            .map(|&id| u32::try_from(id))
            .collect::<std::result::Result<Vec<u32>, _>>()
            .map_err(|_| {
                file.error("tensor `input_ids` holds a negative or too large id".into())
            })?;
        let (pixel_shape, pixels) = file.f32s("pixel_values", None)?;
        if !matches!(pixel_shape.as_slice(), [_, 3, _, _]) {
            return Err(file.error(format!(
                "tensor `pixel_values` has shape {pixel_shape:?}, expected [cameras, 3, S, S]"
            )));
        }
        let (state_shape, state) = file.f32s("state", None)?;
        if !matches!(state_shape.as_slice(), [1, 1, _]) {
            return Err(file.error(format!(
                "tensor `state` has shape {state_shape:?}, expected [1, 1, max_state_dim]"
            )));
        }
        let (_, embodiment) = file.i64s("embodiment_id", Some(&[1]))?;
        let embodiment = usize::try_from(embodiment[0])
            .map_err(|_| file.error(format!("embodiment_id {} is negative", embodiment[0])))?;
        let noise = file.optional_f32_tensor("noise", device)?;
        Ok(Self {
            inputs: GrootInputs {
                input_ids,
                pixel_values: Tensor::from_vec(pixels, pixel_shape, device)?,
                state,
                embodiment,
            },
            noise,
        })
    }
}
