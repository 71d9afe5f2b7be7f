//! A deterministic stand-in policy for tests, the `fake_server` example and
//! client bring-up (`vla serve --fake` could use it).
//!
//! Inputs: `observation.images.base` (uint8/float image of `image_size`),
//! `observation.state` (`state_dim` floats), optional `prompt`.
//! Output: `actions[t][d] = state[d % state_dim] + 0.01·t + 0.1·mean(image) + 0.001·len(prompt)`
//! (see [`FakePolicy::expected_actions`]). Prompt `"__fail__"` returns an internal
//! error and `"__panic__"` panics, to exercise the error paths.

use crate::observation::WireObservation;
use crate::protocol::{InputFeature, Metadata, PolicyReply, RequestError, ServedPolicy};
use std::time::Duration;

pub const IMAGE_KEY: &str = "observation.images.base";
pub const STATE_KEY: &str = "observation.state";
pub const PROMPT_KEY: &str = "prompt";

#[derive(Debug, Clone)]
pub struct FakePolicy {
    pub image_size: (usize, usize),
    pub state_dim: usize,
    pub chunk_size: usize,
    pub action_dim: usize,
    pub execution_horizon: usize,
    /// Simulated inference time.
    pub delay: Duration,
    /// Number of `infer` calls so far.
    pub calls: u64,
}

impl Default for FakePolicy {
    fn default() -> Self {
        FakePolicy {
            image_size: (224, 224),
            state_dim: 8,
            chunk_size: 10,
            action_dim: 7,
            execution_horizon: 5,
            delay: Duration::ZERO,
            calls: 0,
        }
    }
}

impl FakePolicy {
    /// The chunk `infer` returns for these inputs (row-major chunk × action_dim).
    pub fn expected_actions(&self, state: &[f32], image_mean: f64, prompt_len: usize) -> Vec<f32> {
        let bias = (0.1 * image_mean + 0.001 * prompt_len as f64) as f32;
        let mut out = Vec::with_capacity(self.chunk_size * self.action_dim);
        for t in 0..self.chunk_size {
            for d in 0..self.action_dim {
                out.push(state[d % state.len()] + 0.01 * t as f32 + bias);
            }
        }
        out
    }
}

impl ServedPolicy for FakePolicy {
    fn metadata(&self) -> Metadata {
        let (h, w) = self.image_size;
        Metadata {
            model_name: "fake".into(),
            chunk_size: self.chunk_size,
            action_dim: self.action_dim,
            execution_horizon: self.execution_horizon,
            input_features: vec![
                InputFeature::new(IMAGE_KEY, "uint8", vec![h, w, 3]),
                InputFeature::new(STATE_KEY, "float32", vec![self.state_dim]),
                InputFeature::new(PROMPT_KEY, "str", vec![]),
            ],
            extra: vec![],
        }
    }

    fn infer(&mut self, obs: &WireObservation) -> Result<PolicyReply, RequestError> {
        self.calls += 1;
        let (h, w) = self.image_size;
        let image = obs.image_sized(IMAGE_KEY, h, w)?;
        let state = obs.f32_vector_len(STATE_KEY, self.state_dim)?;
        let prompt = obs.string_opt(PROMPT_KEY)?.unwrap_or_default();
        match prompt.as_str() {
            "__fail__" => return Err(RequestError::Internal("fake policy asked to fail".into())),
            "__panic__" => panic!("fake policy asked to panic"),
            _ => {}
        }
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        let mean = image.data.iter().map(|&x| x as f64).sum::<f64>() / image.data.len() as f64;
        let actions = self.expected_actions(&state, mean, prompt.chars().count());
        Ok(PolicyReply::new(actions, self.chunk_size, self.action_dim)
            .with_execution_horizon(self.execution_horizon))
    }
}
