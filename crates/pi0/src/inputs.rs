//! π0's inputs: π0.5's prefix inputs and the state, normalised and zero-padded to
//! `max_state_dim`, as lerobot's `sample_actions` takes them.
//!
//! The raw-inputs file of `vla infer --inputs` is π0.5's (`image0…`, `image_mask0…`, `tokens`,
//! `token_mask`, optionally `noise` f32 (1, chunk, max_action_dim)) plus `state` f32
//! (1, max_state_dim).

use std::path::Path;

use candle_core::{Device, Tensor};
use vla_core::tensor_file::{read_input_file, TensorFile};
use vla_core::Result;
use vla_pi05::PrefixInputs;

/// One observation as the π0 network takes it.
#[derive(Debug, Clone)]
pub struct Pi0Inputs {
    pub prefix: PrefixInputs,
    /// `max_state_dim` values: normalised, zero-padded.
    pub state: Vec<f32>,
}

#[derive(Debug, Clone)]
pub struct RawInputs {
    pub inputs: Pi0Inputs,
    pub noise: Option<Tensor>,
}

impl RawInputs {
    /// `max_state_dim` is the checkpoint's: the file's `state` must have that shape.
    pub fn load(path: &Path, max_state_dim: usize, device: &Device) -> Result<Self> {
        let data = read_input_file(path)?;
        let file = TensorFile::parse(path, &data)?;
        let prefix = vla_pi05::RawInputs::read(&file, device)?;
        let (_, state) = file.f32s("state", Some(&[1, max_state_dim]))?;
        Ok(Self {
            inputs: Pi0Inputs {
                prefix: prefix.prefix,
                state,
            },
            noise: prefix.noise,
        })
    }
}
