//! The trait every horizon strategy implements and the chunk types it works on:
//! what a strategy asks of the policy, what the policy predicted, and what the
//! strategy decided.

use crate::alg::HorizonEstimate;
use crate::attention::Attention;
use crate::error::HorizonError;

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

    pub(super) fn chunk_len(&self) -> usize {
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

    pub(super) fn prefix_of(chunk_actions: &[f32], horizon: usize, action_dim: usize) -> Self {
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
