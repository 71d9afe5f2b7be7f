//! Horizon strategies: AutoHorizon and the baselines of the paper, behind one
//! trait so a controller can swap them from a command-line string.

use std::fmt;
use std::str::FromStr;

use crate::alg::{estimate_normalized, AutoHorizonConfig, HorizonEstimate};
use crate::attention::Attention;
use crate::error::HorizonError;
use crate::rng::SplitMix64;

/// What a strategy needs from the policy *before* the chunk is predicted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkRequest {
    /// Capture the action attention of this 0-based denoising step.
    pub capture_step: Option<usize>,
    /// How many chunks to sample from independent noise draws (sharing one
    /// prefix KV cache, in one batched pass). `1` means the usual single chunk.
    pub samples: usize,
}

impl ChunkRequest {
    /// One chunk, no attention: what Static, Random and ActionTrigger need.
    pub const PLAIN: ChunkRequest = ChunkRequest {
        capture_step: None,
        samples: 1,
    };
}

impl Default for ChunkRequest {
    fn default() -> Self {
        Self::PLAIN
    }
}

/// A chunk as the policy predicted it.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedChunk {
    /// `p×d` actions, row-major.
    pub actions: Vec<f32>,
    /// `p`, the number of actions in the chunk.
    pub prediction_horizon: usize,
    /// `d`, the dimension of one action.
    pub action_dim: usize,
    /// The captured attention, when [`ChunkRequest::capture_step`] asked for it.
    pub attention: Option<Attention>,
    /// When [`ChunkRequest::samples`] > 1: **all** sampled chunks, each `p×d`
    /// row-major (`actions` may repeat one of them).
    pub samples: Vec<Vec<f32>>,
}

impl PredictedChunk {
    /// A plain chunk without attention or extra samples.
    pub fn new(actions: Vec<f32>, prediction_horizon: usize, action_dim: usize) -> Self {
        Self {
            actions,
            prediction_horizon,
            action_dim,
            attention: None,
            samples: Vec::new(),
        }
    }

    /// Attach the captured attention.
    pub fn with_attention(mut self, attention: Attention) -> Self {
        self.attention = Some(attention);
        self
    }

    /// Attach the sampled chunks (all of them).
    pub fn with_samples(mut self, samples: Vec<Vec<f32>>) -> Self {
        self.samples = samples;
        self
    }

    /// Action `i` of the chunk (panics if `i ≥ p`, like slice indexing).
    pub fn action(&self, i: usize) -> &[f32] {
        &self.actions[i * self.action_dim..(i + 1) * self.action_dim]
    }

    /// Check that `actions` really is `p×d` with `p, d ≥ 1`.
    pub fn validate(&self) -> Result<(), HorizonError> {
        if self.prediction_horizon == 0 || self.action_dim == 0 {
            return Err(HorizonError::EmptyChunk {
                prediction_horizon: self.prediction_horizon,
                action_dim: self.action_dim,
            });
        }
        let expected = self.chunk_len();
        if self.actions.len() != expected {
            return Err(HorizonError::ChunkShapeMismatch {
                prediction_horizon: self.prediction_horizon,
                action_dim: self.action_dim,
                expected,
                actual: self.actions.len(),
            });
        }
        Ok(())
    }

    fn chunk_len(&self) -> usize {
        self.prediction_horizon.saturating_mul(self.action_dim)
    }
}

/// What a strategy decided for one chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Execution horizon `e ∈ [1, p]`.
    pub horizon: usize,
    /// Dimension of one action.
    pub action_dim: usize,
    /// The `horizon×d` actions to execute, row-major (for UncertaintyProxy the
    /// prefix of the mean chunk, otherwise the prefix of the predicted chunk).
    pub actions: Vec<f32>,
    /// AutoHorizon's diagnostics, for the other strategies `None`.
    pub estimate: Option<HorizonEstimate>,
}

impl Decision {
    /// Executed action `i` (panics if `i ≥ horizon`).
    pub fn action(&self, i: usize) -> &[f32] {
        &self.actions[i * self.action_dim..(i + 1) * self.action_dim]
    }

    fn prefix_of(chunk_actions: &[f32], horizon: usize, action_dim: usize) -> Self {
        Self {
            horizon,
            action_dim,
            actions: chunk_actions[..horizon * action_dim].to_vec(),
            estimate: None,
        }
    }
}

/// A rule that decides how many actions of a predicted chunk to execute.
pub trait HorizonStrategy {
    /// What the policy must produce for the next chunk.
    fn request(&self) -> ChunkRequest;
    /// Decide the execution horizon of `chunk`.
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError>;
}

impl<S: HorizonStrategy + ?Sized> HorizonStrategy for Box<S> {
    fn request(&self) -> ChunkRequest {
        (**self).request()
    }
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        (**self).decide(chunk)
    }
}

impl<S: HorizonStrategy + ?Sized> HorizonStrategy for &mut S {
    fn request(&self) -> ChunkRequest {
        (**self).request()
    }
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        (**self).decide(chunk)
    }
}

// ---------------------------------------------------------------------------

/// Static Oracle: always execute `e` actions (clamped to the chunk length,
/// since actions beyond `p` do not exist).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StaticHorizon {
    horizon: usize,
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
    threshold: f64,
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
    threshold: f64,
    samples: usize,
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

/// AutoHorizon as a strategy: asks for the attention of
/// [`AutoHorizonConfig::capture_step`] and runs Alg. 1 on it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AutoHorizon {
    config: AutoHorizonConfig,
}

impl AutoHorizon {
    pub fn new(config: AutoHorizonConfig) -> Result<Self, HorizonError> {
        config.validate()?;
        Ok(Self { config })
    }

    pub fn config(&self) -> &AutoHorizonConfig {
        &self.config
    }
}

impl HorizonStrategy for AutoHorizon {
    fn request(&self) -> ChunkRequest {
        ChunkRequest {
            capture_step: Some(self.config.capture_step),
            samples: 1,
        }
    }

    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        chunk.validate()?;
        let attention = chunk
            .attention
            .as_ref()
            .ok_or(HorizonError::MissingAttention)?;
        let p = attention.prediction_horizon();
        if p != chunk.prediction_horizon {
            return Err(HorizonError::AttentionChunkMismatch {
                attention_p: p,
                chunk_p: chunk.prediction_horizon,
            });
        }
        let s = attention.normalized()?;
        let estimate = estimate_normalized(&s, p, &self.config);
        let mut decision = Decision::prefix_of(&chunk.actions, estimate.horizon, chunk.action_dim);
        decision.estimate = Some(estimate);
        Ok(decision)
    }
}

// ---------------------------------------------------------------------------

/// Any of the strategies above, chosen at run time (e.g. from a CLI flag).
///
/// Parses from `autohorizon`, `static:E`, `random`, `random:SEED`,
/// `action-trigger:T`, `uncertainty:T` and `uncertainty:T:K`; displays back to
/// the same form.
#[derive(Debug, Clone, PartialEq)]
pub enum Strategy {
    AutoHorizon(AutoHorizon),
    Static(StaticHorizon),
    Random(RandomHorizon),
    ActionTrigger(ActionTrigger),
    UncertaintyProxy(UncertaintyProxy),
}

impl HorizonStrategy for Strategy {
    fn request(&self) -> ChunkRequest {
        match self {
            Strategy::AutoHorizon(s) => s.request(),
            Strategy::Static(s) => s.request(),
            Strategy::Random(s) => s.request(),
            Strategy::ActionTrigger(s) => s.request(),
            Strategy::UncertaintyProxy(s) => s.request(),
        }
    }

    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        match self {
            Strategy::AutoHorizon(s) => s.decide(chunk),
            Strategy::Static(s) => s.decide(chunk),
            Strategy::Random(s) => s.decide(chunk),
            Strategy::ActionTrigger(s) => s.decide(chunk),
            Strategy::UncertaintyProxy(s) => s.decide(chunk),
        }
    }
}

impl fmt::Display for Strategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Strategy::AutoHorizon(_) => write!(f, "autohorizon"),
            Strategy::Static(s) => write!(f, "static:{}", s.horizon()),
            Strategy::Random(s) => write!(f, "random:{}", s.seed()),
            Strategy::ActionTrigger(s) => write!(f, "action-trigger:{}", s.threshold()),
            Strategy::UncertaintyProxy(s) => {
                write!(f, "uncertainty:{}:{}", s.threshold(), s.samples())
            }
        }
    }
}

/// A strategy string that did not parse; the message names the bad part.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid horizon strategy `{input}`: {reason}")]
pub struct ParseStrategyError {
    pub input: String,
    pub reason: String,
}

const STRATEGY_FORMS: &str =
    "expected autohorizon, static:E, random[:SEED], action-trigger:T or uncertainty:T[:K]";

impl FromStr for Strategy {
    type Err = ParseStrategyError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let fail = |reason: String| ParseStrategyError {
            input: input.to_string(),
            reason,
        };
        let parts: Vec<&str> = input.trim().split(':').collect();
        let arity = |allowed: &[usize]| -> Result<(), ParseStrategyError> {
            if allowed.contains(&parts.len()) {
                Ok(())
            } else {
                Err(fail(format!(
                    "`{}` takes {} argument(s) but got {}",
                    parts[0],
                    allowed
                        .iter()
                        .map(|n| (n - 1).to_string())
                        .collect::<Vec<_>>()
                        .join(" or "),
                    parts.len() - 1
                )))
            }
        };
        let threshold = |what: &str, text: &str| -> Result<f64, ParseStrategyError> {
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
                _ => Err(fail(format!(
                    "{what} `{text}` is not a finite non-negative number"
                ))),
            }
        };

        match parts[0] {
            "autohorizon" => {
                arity(&[1])?;
                Ok(Strategy::AutoHorizon(AutoHorizon::default()))
            }
            "static" => {
                arity(&[2])?;
                match parts[1].parse::<usize>() {
                    Ok(e) if e >= 1 => Ok(Strategy::Static(StaticHorizon { horizon: e })),
                    _ => Err(fail(format!(
                        "static horizon `{}` is not a positive integer",
                        parts[1]
                    ))),
                }
            }
            "random" => {
                arity(&[1, 2])?;
                let seed = match parts.get(1) {
                    None => RandomHorizon::DEFAULT_SEED,
                    Some(text) => text.parse::<u64>().map_err(|_| {
                        fail(format!(
                            "random seed `{text}` is not a non-negative integer"
                        ))
                    })?,
                };
                Ok(Strategy::Random(RandomHorizon::new(seed)))
            }
            "action-trigger" => {
                arity(&[2])?;
                let t = threshold("action-trigger threshold", parts[1])?;
                Ok(Strategy::ActionTrigger(ActionTrigger { threshold: t }))
            }
            "uncertainty" => {
                arity(&[2, 3])?;
                let t = threshold("uncertainty threshold", parts[1])?;
                let k = match parts.get(2) {
                    None => UncertaintyProxy::DEFAULT_SAMPLES,
                    Some(text) => match text.parse::<usize>() {
                        Ok(k) if k >= 2 => k,
                        _ => {
                            return Err(fail(format!(
                                "uncertainty sample count `{text}` is not an integer >= 2"
                            )))
                        }
                    },
                };
                Ok(Strategy::UncertaintyProxy(UncertaintyProxy {
                    threshold: t,
                    samples: k,
                }))
            }
            other => Err(fail(format!(
                "unknown strategy `{other}`; {STRATEGY_FORMS}"
            ))),
        }
    }
}
