//! π0.5's velocity field — the action expert reading the prefix cache, integrated from t = 1
//! (noise) to t = 0 (actions) on the shared Euler loop of `vla-core` — and its sampling entry
//! points.

use candle_core::{Module, Tensor};
use std::time::{Duration, Instant};

use vla_backbone::AttentionObserver;
use vla_core::capture::{scatter_step, StepObserver};
use vla_core::flow::{integrate, SampleOptions, VelocityField};
use vla_core::{AttentionCapture, Intervention, PolicyError, Result};

use crate::model::Pi05;
use crate::prefix::{PrefixCache, PrefixInputs};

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

/// π0.5's velocity field: the action expert over one prefix cache, from t = 1 (noise) to
/// t = 0 with dt = −1/steps, the intervention (if any) applied at every step.
struct ExpertField<'a> {
    model: &'a Pi05,
    prefix: &'a PrefixCache,
    intervention: Option<Intervention>,
}

impl<'a> VelocityField for ExpertField<'a> {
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
            language: &self.prefix.layout.language,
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
        self.model.velocity(self.prefix, x_t, t as f32, observer)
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

impl Pi05 {
    /// Sine-cosine embedding of the flow time, computed in f64 and rounded to f32 as the
    /// reference does, followed by the time MLP: silu(out(silu(in(emb)))). Returns (1, width).
    fn time_condition(&self, t: f32) -> Result<Tensor> {
        let width = self.cfg.expert.width;
        let (min_p, max_p) = (self.cfg.min_period, self.cfg.max_period);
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
        let embedding = Tensor::from_vec(embedding, (1, width), &self.device)?;
        let hidden = candle_nn::ops::silu(&self.time_mlp_in.forward(&embedding)?)?;
        Ok(candle_nn::ops::silu(&self.time_mlp_out.forward(&hidden)?)?)
    }

    /// One velocity evaluation v(x_t, t) for a batch of noisy chunks (B, chunk, action_dim).
    pub fn velocity(
        &self,
        prefix: &PrefixCache,
        x_t: &Tensor,
        t: f32,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        let chunk = x_t.dims()[1];
        let cond = self.time_condition(t)?;
        let tokens = self.action_in_proj.forward(x_t)?;
        let offset = prefix.len() as i64;
        let positions: Vec<i64> = (0..chunk as i64).map(|i| offset + i).collect();
        let rope = self.expert_rope.table(&positions, &self.device)?;
        let hidden =
            self.expert
                .forward_with_cache(&tokens, Some(&cond), &rope, &prefix.kv, observer)?;
        Ok(self.action_out_proj.forward(&hidden)?)
    }

    /// Integrates the flow from `noise` (B, chunk, max_action_dim) to actions, reusing the
    /// prefix cache at every step; B > 1 draws several chunks from one prefix pass.
    pub fn sample(
        &self,
        prefix: &PrefixCache,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<Sample> {
        let expected = [self.cfg.chunk_size, self.cfg.max_action_dim];
        if noise.rank() != 3 || noise.dims()[1..] != expected {
            return Err(PolicyError::Input(format!(
                "noise has shape {:?}, expected [B, {}, {}]",
                noise.dims(),
                expected[0],
                expected[1]
            )));
        }
        let steps = options.num_steps.unwrap_or(self.cfg.num_inference_steps);
        let field = ExpertField {
            model: self,
            prefix,
            intervention: options.intervention,
        };
        let trajectory = integrate(&field, noise, steps, &options.capture, options.rtc.as_ref())?;
        let mut capture_time = Duration::ZERO;
        let (mut weights, mut action_weights) = (Vec::new(), Vec::new());
        let mut captured_steps = Vec::with_capacity(trajectory.captured.len());
        for (step, observer) in &trajectory.captured {
            capture_time += observer.record_time;
            let started = Instant::now();
            if let Some(recorded) = &observer.recorded {
                scatter_step(recorded, &prefix.layout, &mut weights, &mut action_weights)?;
            }
            capture_time += started.elapsed();
            captured_steps.push(*step);
        }
        let attention = (!captured_steps.is_empty()).then(|| AttentionCapture {
            steps: captured_steps,
            layers: self.cfg.expert.depth,
            heads: self.cfg.expert.num_heads,
            queries: self.cfg.chunk_size,
            keys: prefix.layout.logical_prefix_len + self.cfg.chunk_size,
            weights,
            action_weights,
            layout: prefix.layout.clone(),
        });
        Ok(Sample {
            actions: trajectory.actions,
            attention,
            capture_time,
        })
    }

    /// `sample_actions` of the reference: prefix pass, then the Euler loop.
    pub fn sample_actions(
        &self,
        inputs: &PrefixInputs,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<Sample> {
        let prefix = self.encode_prefix(inputs)?;
        self.sample(&prefix, noise, options)
    }
}
