//! A synchronous chunk runner for a control loop: one action per tick,
//! re-planning when the executed prefix of the current chunk is used up.

use std::collections::BTreeMap;
use std::ops::Range;

use crate::error::HorizonError;
use crate::metrics::{self, Smoothness};
use crate::strategy::{ChunkRequest, Decision, HorizonStrategy, PredictedChunk};

/// The policy side of the runner: predict one chunk for an observation.
pub trait ChunkPolicy {
    type Observation;
    type Error: std::error::Error + 'static;

    /// Predict a chunk, honouring `request` (capture the attention of
    /// `request.capture_step`, sample `request.samples` chunks).
    fn predict(
        &mut self,
        observation: &Self::Observation,
        request: &ChunkRequest,
    ) -> Result<PredictedChunk, Self::Error>;
}

/// Why a runner step failed.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError<E: std::error::Error + 'static> {
    #[error("policy failed to predict a chunk: {0}")]
    Policy(#[source] E),
    #[error("horizon strategy rejected the predicted chunk: {0}")]
    Strategy(#[from] HorizonError),
    #[error("strategy decided horizon {horizon} for a chunk of {prediction_horizon} actions; a horizon must lie in [1, p]")]
    HorizonOutOfRange {
        horizon: usize,
        prediction_horizon: usize,
    },
    #[error("policy switched action dimension from {expected} to {got} mid-rollout; call reset() between embodiments")]
    ActionDimChanged { expected: usize, got: usize },
}

/// One planned chunk in a rollout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkRecord {
    /// Control tick at which the chunk was predicted (0-based).
    pub start_tick: usize,
    /// `p` of the predicted chunk.
    pub prediction_horizon: usize,
    /// The execution horizon the strategy chose.
    pub horizon: usize,
    /// Actions actually handed out (less than `horizon` only for the last
    /// chunk of a rollout that stopped early).
    pub executed: usize,
}

/// Everything a rollout produced: per-chunk horizons and executed actions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RolloutRecord {
    chunks: Vec<ChunkRecord>,
    executed_actions: Vec<f32>,
    action_dim: Option<usize>,
}

impl RolloutRecord {
    /// The planned chunks, in order.
    pub fn chunks(&self) -> &[ChunkRecord] {
        &self.chunks
    }

    /// The chosen execution horizon of every chunk, in order.
    pub fn horizons(&self) -> Vec<usize> {
        self.chunks.iter().map(|c| c.horizon).collect()
    }

    /// All executed actions, `ticks × action_dim`, row-major.
    pub fn executed_actions(&self) -> &[f32] {
        &self.executed_actions
    }

    /// Action dimension, once the first chunk arrived.
    pub fn action_dim(&self) -> Option<usize> {
        self.action_dim
    }

    /// Number of control ticks (= executed actions).
    pub fn ticks(&self) -> usize {
        self.action_dim
            .map_or(0, |d| self.executed_actions.len() / d)
    }

    /// Horizon → number of chunks that used it: the distribution of Fig. 5.
    pub fn horizon_histogram(&self) -> BTreeMap<usize, usize> {
        let mut histogram = BTreeMap::new();
        for chunk in &self.chunks {
            *histogram.entry(chunk.horizon).or_insert(0) += 1;
        }
        histogram
    }

    /// Mean chosen horizon (the number in Fig. 5's legend); `None` before any chunk.
    pub fn mean_horizon(&self) -> Option<f64> {
        if self.chunks.is_empty() {
            return None;
        }
        let total: usize = self.chunks.iter().map(|c| c.horizon).sum();
        Some(total as f64 / self.chunks.len() as f64)
    }

    /// Joint velocity norms over all action dimensions (see [`crate::metrics`]).
    pub fn joint_velocity_norms(&self, control_dt: f64) -> Result<Vec<f64>, HorizonError> {
        self.joint_velocity_norms_of(0..self.action_dim.unwrap_or(0), control_dt)
    }

    /// Joint velocity norms over the action dimensions in `joints` only.
    pub fn joint_velocity_norms_of(
        &self,
        joints: Range<usize>,
        control_dt: f64,
    ) -> Result<Vec<f64>, HorizonError> {
        match self.action_dim {
            // Nothing executed yet: no velocities, but still check control_dt.
            None => metrics::joint_velocity_norms(&[], 1, 0..0, control_dt),
            Some(d) => metrics::joint_velocity_norms(&self.executed_actions, d, joints, control_dt),
        }
    }

    /// Smoothness over all action dimensions (see [`crate::metrics`]).
    pub fn smoothness(&self, control_dt: f64) -> Result<Smoothness, HorizonError> {
        self.smoothness_of(0..self.action_dim.unwrap_or(0), control_dt)
    }

    /// Smoothness over the action dimensions in `joints` only.
    pub fn smoothness_of(
        &self,
        joints: Range<usize>,
        control_dt: f64,
    ) -> Result<Smoothness, HorizonError> {
        metrics::executed_smoothness(&self.executed_actions, self.action_dim, joints, control_dt)
    }
}

/// Drives a [`ChunkPolicy`] with a [`HorizonStrategy`], one action per tick.
pub struct ChunkRunner<P: ChunkPolicy, S: HorizonStrategy> {
    policy: P,
    strategy: S,
    plan: Option<Decision>,
    /// Index of the next action of `plan` to hand out.
    cursor: usize,
    record: RolloutRecord,
}

impl<P: ChunkPolicy, S: HorizonStrategy> ChunkRunner<P, S> {
    pub fn new(policy: P, strategy: S) -> Self {
        Self {
            policy,
            strategy,
            plan: None,
            cursor: 0,
            record: RolloutRecord::default(),
        }
    }

    /// The action to apply at this control tick. Predicts a new chunk from
    /// `observation` only when the executed prefix of the current one is used
    /// up; otherwise `observation` is ignored (that is what open-loop chunk
    /// execution means).
    pub fn step(
        &mut self,
        observation: &P::Observation,
    ) -> Result<Vec<f32>, RunnerError<P::Error>> {
        if self.remaining_in_chunk() == 0 {
            self.replan(observation)?;
        }
        let plan = self.plan.as_ref().expect("replan leaves a non-empty plan");
        let action = plan.action(self.cursor).to_vec();
        self.cursor += 1;
        self.record.executed_actions.extend_from_slice(&action);
        if let Some(chunk) = self.record.chunks.last_mut() {
            chunk.executed += 1;
        }
        Ok(action)
    }

    fn replan(&mut self, observation: &P::Observation) -> Result<(), RunnerError<P::Error>> {
        let request = self.strategy.request();
        let chunk = self
            .policy
            .predict(observation, &request)
            .map_err(RunnerError::Policy)?;
        let decision = self.strategy.decide(&chunk)?;
        if decision.horizon == 0
            || decision.horizon > chunk.prediction_horizon
            || decision.actions.len() != decision.horizon * decision.action_dim
        {
            return Err(RunnerError::HorizonOutOfRange {
                horizon: decision.horizon,
                prediction_horizon: chunk.prediction_horizon,
            });
        }
        match self.record.action_dim {
            Some(expected) if expected != decision.action_dim => {
                return Err(RunnerError::ActionDimChanged {
                    expected,
                    got: decision.action_dim,
                })
            }
            _ => self.record.action_dim = Some(decision.action_dim),
        }
        self.record.chunks.push(ChunkRecord {
            start_tick: self.record.ticks(),
            prediction_horizon: chunk.prediction_horizon,
            horizon: decision.horizon,
            executed: 0,
        });
        self.plan = Some(decision);
        self.cursor = 0;
        Ok(())
    }

    /// Actions left in the current executed prefix (0 means the next step re-plans).
    pub fn remaining_in_chunk(&self) -> usize {
        self.plan
            .as_ref()
            .map_or(0, |plan| plan.horizon - self.cursor)
    }

    /// The decision currently being executed.
    pub fn current_decision(&self) -> Option<&Decision> {
        self.plan.as_ref()
    }

    /// Start a new episode: drop the current plan and the record. The strategy
    /// keeps its state, so a seeded Random strategy continues its one stream.
    pub fn reset(&mut self) {
        self.plan = None;
        self.cursor = 0;
        self.record = RolloutRecord::default();
    }

    /// What the rollout produced so far.
    pub fn record(&self) -> &RolloutRecord {
        &self.record
    }

    /// Take the record out, leaving an empty one (the plan is kept).
    pub fn take_record(&mut self) -> RolloutRecord {
        std::mem::take(&mut self.record)
    }

    pub fn policy(&self) -> &P {
        &self.policy
    }

    pub fn policy_mut(&mut self) -> &mut P {
        &mut self.policy
    }

    pub fn strategy(&self) -> &S {
        &self.strategy
    }

    pub fn strategy_mut(&mut self) -> &mut S {
        &mut self.strategy
    }

    pub fn into_parts(self) -> (P, S) {
        (self.policy, self.strategy)
    }
}
