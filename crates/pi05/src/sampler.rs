//! The π families' sampling: an [`ActionExpert`]'s velocity field integrated from t = 1
//! (noise) to t = 0 (actions) on the shared Euler loop of `vla-core`, with the captured steps'
//! attention laid over the expert's logical keys. π0 and π0.5 sample the same way (lerobot's
//! `sample_actions` and `denoise_step` differ only in what the expert reads); each implements
//! the trait (π0.5 in `model.rs`).

use candle_core::{Device, Tensor};
use std::time::{Duration, Instant};

use vla_backbone::AttentionObserver;
use vla_core::capture::{scatter_step, StepObserver};
use vla_core::flow::{integrate, SampleOptions, VelocityField};
use vla_core::{AttentionCapture, Intervention, KeyLayout, PolicyError, Result};

use crate::config::ModelConfig;
use crate::pi_core::PiCore;

#[derive(Debug, Clone)]
pub struct Sample {
    /// (B, chunk, max_action_dim), in the model's normalised action space.
    pub actions: Tensor,
    pub attention: Option<AttentionCapture>,
    /// Time spent recording attention (zero without capture): taking each layer's weights
    /// and laying them over the logical keys. This is all the work capture adds — the expert
    /// computes its attention probabilities either way — so it measures the capture's cost
    /// without the run-to-run noise of timing the loop with and without it.
    pub capture_time: Duration,
}

/// A π-family action expert over one encoded observation: the velocity of the flow and the
/// logical layout of the keys its action queries read before the actions themselves.
pub trait ActionExpert {
    /// What one observation was encoded into (π0.5: the prefix cache).
    type Encoded;
    fn core(&self) -> &PiCore;
    fn config(&self) -> &ModelConfig {
        &self.core().cfg
    }
    /// The keys before the actions, in the reference's logical layout.
    fn key_layout(encoded: &Self::Encoded) -> &KeyLayout;
    /// One velocity evaluation v(x_t, t) for a batch of noisy chunks (B, chunk, action_dim).
    fn velocity(
        &self,
        encoded: &Self::Encoded,
        x_t: &Tensor,
        t: f32,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor>;
}

/// The velocity field of an [`ActionExpert`] over one encoding, from t = 1 (noise) to t = 0
/// with dt = −1/steps, the intervention (if any) applied at every step.
struct ExpertField<'a, E: ActionExpert> {
    model: &'a E,
    encoded: &'a E::Encoded,
    intervention: Option<Intervention>,
}

impl<'a, E: ActionExpert> VelocityField for ExpertField<'a, E> {
    type Observer = StepObserver<'a>;

    fn time(&self, step: usize, steps: usize) -> (f64, f64) {
        let dt = -1.0 / steps as f64;
        (1.0 + step as f64 * dt, dt)
    }

    /// lerobot's `tau = 1 − time` and x̂₁ = x_t − time·v (`RTCProcessor.denoise_step`).
    fn rtc_position(&self, step: usize, steps: usize) -> (f64, f64) {
        let (time, _) = self.time(step, steps);
        (1.0 - time, -time)
    }

    fn observer(&self, capture: bool) -> Option<StepObserver<'a>> {
        (capture || self.intervention.is_some()).then(|| StepObserver {
            intervention: self.intervention,
            language: &E::key_layout(self.encoded).language,
            recorded: capture.then(Vec::new),
            record_time: Duration::ZERO,
        })
    }

    fn velocity(
        &self,
        x_t: &Tensor,
        t: f64,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        self.model.velocity(self.encoded, x_t, t as f32, observer)
    }
}

/// `torch.linspace(0, 1, n)` in f64, reproduced point for point: the second half is counted
/// back from the end, which changes the last bits of the time embedding.
fn linspace_unit(n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![0.0];
    }
    let step = 1.0 / (n - 1) as f64;
    let half = n / 2;
    (0..n)
        .map(|i| {
            if i < half {
                step * i as f64
            } else {
                1.0 - step * (n - 1 - i) as f64
            }
        })
        .collect()
}

/// lerobot's `create_sinusoidal_pos_embedding` of the flow time: computed in f64 and rounded
/// to f32 as the reference does, [sin | cos] over `width` channels. Returns (1, width).
pub fn time_embedding(cfg: &ModelConfig, t: f32, device: &Device) -> Result<Tensor> {
    let width = cfg.expert.width;
    let (min_p, max_p) = (cfg.min_period, cfg.max_period);
    let angles: Vec<f64> = linspace_unit(width / 2)
        .into_iter()
        .map(|f| {
            let period = min_p * (max_p / min_p).powf(f);
            (1.0 / period * 2.0 * std::f64::consts::PI) * t as f64
        })
        .collect();
    let embedding: Vec<f32> = angles
        .iter()
        .map(|a| a.sin() as f32)
        .chain(angles.iter().map(|a| a.cos() as f32))
        .collect();
    Ok(Tensor::from_vec(embedding, (1, width), device)?)
}

/// Integrates `expert`'s flow from `noise` (B, chunk, max_action_dim) to actions over one
/// encoding, reused at every step; B > 1 draws several chunks from one encoding. The captured
/// steps' attention is laid over the expert's logical keys, then the actions.
pub fn sample_flow<E: ActionExpert>(
    expert: &E,
    encoded: &E::Encoded,
    noise: &Tensor,
    options: &SampleOptions,
) -> Result<Sample> {
    let cfg = expert.config();
    let expected = [cfg.chunk_size, cfg.max_action_dim];
    if noise.rank() != 3 || noise.dims()[1..] != expected {
        return Err(PolicyError::Input(format!(
            "noise has shape {:?}, expected [B, {}, {}]",
            noise.dims(),
            expected[0],
            expected[1]
        )));
    }
    let steps = options.num_steps.unwrap_or(cfg.num_inference_steps);
    let field = ExpertField {
        model: expert,
        encoded,
        intervention: options.intervention,
    };
    let trajectory = integrate(&field, noise, steps, &options.capture, options.rtc.as_ref())?;
    let layout = E::key_layout(encoded);
    let mut capture_time = Duration::ZERO;
    let (mut weights, mut action_weights) = (Vec::new(), Vec::new());
    let mut captured_steps = Vec::with_capacity(trajectory.captured.len());
    for (step, observer) in &trajectory.captured {
        capture_time += observer.record_time;
        let started = Instant::now();
        if let Some(recorded) = &observer.recorded {
            scatter_step(recorded, layout, &mut weights, &mut action_weights)?;
        }
        capture_time += started.elapsed();
        captured_steps.push(*step);
    }
    let attention = (!captured_steps.is_empty()).then(|| AttentionCapture {
        steps: captured_steps,
        layers: cfg.expert.depth,
        heads: cfg.expert.num_heads,
        queries: cfg.chunk_size,
        keys: layout.logical_prefix_len + cfg.chunk_size,
        weights,
        action_weights,
        layout: layout.clone(),
    });
    Ok(Sample {
        actions: trajectory.actions,
        attention,
        capture_time,
    })
}
