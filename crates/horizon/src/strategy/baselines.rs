//! The paper's baselines: Static Oracle, Random, Action Trigger and
//! Uncertainty Proxy.

use crate::error::HorizonError;
use crate::rng::SplitMix64;
use crate::strategy::interface::{ChunkRequest, Decision, HorizonStrategy, PredictedChunk};

/// Static Oracle: always execute `e` actions (clamped to the chunk length,
/// since actions beyond `p` do not exist).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StaticHorizon {
    pub(super) horizon: usize,
}

impl StaticHorizon {
    pub fn new(horizon: usize) -> Result<Self, HorizonError> {
        if horizon == 0 {
            return Err(HorizonError::InvalidParameter {
                strategy: "Static",
                needs: "an execution horizon of at least 1",
            });
        }
        Ok(Self { horizon })
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }
}

impl HorizonStrategy for StaticHorizon {
    fn request(&self) -> ChunkRequest {
        ChunkRequest::PLAIN
    }
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        chunk.validate()?;
        let horizon = self.horizon.min(chunk.prediction_horizon);
        Ok(Decision::prefix_of(
            &chunk.actions,
            horizon,
            chunk.action_dim,
        ))
    }
}

/// Random: `e ~ U{1, …, p}` per chunk, from a seeded RNG so runs reproduce.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RandomHorizon {
    seed: u64,
    rng: SplitMix64,
}

impl RandomHorizon {
    /// Seed used by the string `random` without an explicit seed.
    pub const DEFAULT_SEED: u64 = 0;

    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            rng: SplitMix64::new(seed),
        }
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }
}

impl HorizonStrategy for RandomHorizon {
    fn request(&self) -> ChunkRequest {
        ChunkRequest::PLAIN
    }
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        chunk.validate()?;
        let horizon = 1 + self.rng.below(chunk.prediction_horizon as u64) as usize;
        Ok(Decision::prefix_of(
            &chunk.actions,
            horizon,
            chunk.action_dim,
        ))
    }
}

/// Action Trigger: execute up to the first large jump, i.e. the first `i` with
/// `‖a[i+1] − a[i]‖₂ > τ_a` gives horizon `i + 1`; no jump gives `p`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionTrigger {
    pub(super) threshold: f64,
}

impl ActionTrigger {
    pub fn new(threshold: f64) -> Result<Self, HorizonError> {
        if !threshold.is_finite() || threshold < 0.0 {
            return Err(HorizonError::InvalidParameter {
                strategy: "ActionTrigger",
                needs: "a finite, non-negative threshold tau_a",
            });
        }
        Ok(Self { threshold })
    }

    pub fn threshold(&self) -> f64 {
        self.threshold
    }
}

impl HorizonStrategy for ActionTrigger {
    fn request(&self) -> ChunkRequest {
        ChunkRequest::PLAIN
    }
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        chunk.validate()?;
        let p = chunk.prediction_horizon;
        let horizon = (0..p - 1)
            .find(|&i| l2_distance(chunk.action(i), chunk.action(i + 1)) > self.threshold)
            .map_or(p, |i| i + 1);
        Ok(Decision::prefix_of(
            &chunk.actions,
            horizon,
            chunk.action_dim,
        ))
    }
}

fn l2_distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = f64::from(y) - f64::from(x);
            d * d
        })
        .sum::<f64>()
        .sqrt()
}

/// Uncertainty Proxy: sample `k` chunks, take the per-step variance across
/// samples averaged over action dimensions, and stop before the first step
/// whose value exceeds `τ_u` (at least 1 action; none exceeding gives `p`).
/// The executed actions are the mean of the samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UncertaintyProxy {
    pub(super) threshold: f64,
    pub(super) samples: usize,
}

impl UncertaintyProxy {
    /// The paper samples 4 chunks per observation.
    pub const DEFAULT_SAMPLES: usize = 4;

    pub fn new(threshold: f64, samples: usize) -> Result<Self, HorizonError> {
        if !threshold.is_finite() || threshold < 0.0 {
            return Err(HorizonError::InvalidParameter {
                strategy: "UncertaintyProxy",
                needs: "a finite, non-negative threshold tau_u",
            });
        }
        if samples < 2 {
            return Err(HorizonError::InvalidParameter {
                strategy: "UncertaintyProxy",
                needs: "at least 2 samples (a variance of one sample is always 0)",
            });
        }
        Ok(Self { threshold, samples })
    }

    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    pub fn samples(&self) -> usize {
        self.samples
    }
}

impl HorizonStrategy for UncertaintyProxy {
    fn request(&self) -> ChunkRequest {
        ChunkRequest {
            capture_step: None,
            samples: self.samples,
        }
    }

    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        chunk.validate()?;
        let k = chunk.samples.len();
        if k < 2 {
            return Err(HorizonError::MissingSamples {
                requested: self.samples,
                got: k,
            });
        }
        let len = chunk.chunk_len();
        for (index, sample) in chunk.samples.iter().enumerate() {
            if sample.len() != len {
                return Err(HorizonError::SampleShapeMismatch {
                    index,
                    expected: len,
                    actual: sample.len(),
                });
            }
        }

        let (p, d) = (chunk.prediction_horizon, chunk.action_dim);
        let mut mean = vec![0.0f64; len];
        for sample in &chunk.samples {
            for (m, &x) in mean.iter_mut().zip(sample) {
                *m += f64::from(x);
            }
        }
        mean.iter_mut().for_each(|m| *m /= k as f64);

        // Population variance (divide by k), the plain Monte-Carlo estimate
        // and numpy's `var` default; the paper does not name a correction.
        let step_uncertainty = |step: usize| -> f64 {
            let range = step * d..(step + 1) * d;
            let total: f64 = chunk
                .samples
                .iter()
                .map(|sample| {
                    sample[range.clone()]
                        .iter()
                        .zip(&mean[range.clone()])
                        .map(|(&x, &m)| (f64::from(x) - m).powi(2))
                        .sum::<f64>()
                })
                .sum();
            total / (k as f64 * d as f64)
        };
        let horizon = (0..p)
            .find(|&t| step_uncertainty(t) > self.threshold)
            .map_or(p, |t| t.max(1));

        Ok(Decision {
            horizon,
            action_dim: d,
            actions: mean[..horizon * d].iter().map(|&m| m as f32).collect(),
            estimate: None,
        })
    }
}
