//! What an asynchronous rollout produced: per-chunk timing (delay, horizon,
//! late ticks, the velocity jump at the switch) and the executed actions.

use std::ops::Range;

use crate::error::HorizonError;
use crate::metrics::{self, Smoothness};

/// One chunk that arrived and was merged into the queue.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RealtimeChunkRecord {
    /// Tick whose observation the chunk was predicted from.
    pub request_tick: usize,
    /// Tick at whose start the chunk was merged (its first tick in charge).
    pub arrival_tick: usize,
    /// Measured delay `arrival_tick − request_tick` (≥ 1).
    pub delay: usize,
    /// The delay estimate after recording `delay`, used for this chunk's plan.
    pub delay_estimate: usize,
    /// Timestep of the chunk's index 0 (lerobot's observation timestep).
    pub obs_timestep: usize,
    /// `p`.
    pub prediction_horizon: usize,
    /// The horizon the strategy read from the chunk.
    pub horizon: usize,
    /// Rows dropped as already executed = the chunk's first executed index
    /// (equal to `delay` unless ticks were held during the inference).
    pub stale: usize,
    /// `e'`, the delay-aware switch index (acted on by `Trigger::Horizon`).
    pub switch_index: usize,
    /// `r`, the index in whose tick the next request is planned.
    pub request_index: usize,
    /// Whether `stale + delay_estimate ≤ p` (see `SwitchPlan::reachable`).
    pub reachable: bool,
    /// Ticks whose action came from the queue while this chunk was the latest.
    pub executed: usize,
    /// Of those, ticks at an index `≥ switch_index` (the next chunk was late).
    pub overrun: usize,
    /// Ticks that held the last action because the queue was empty.
    pub late_ticks: usize,
    /// `‖x[a] − 2·x[a−1] + x[a−2]‖₂` over all action dimensions, `x[t]` the
    /// action executed at tick `t` (held ticks included), `a` the arrival tick:
    /// the change of per-tick velocity across the switch, in action units per
    /// tick (divide by `control_dt` for units/s). `None` with fewer than two
    /// executed ticks before the switch.
    pub velocity_jump: Option<f64>,
}

/// Everything an asynchronous rollout produced.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RealtimeRecord {
    pub(crate) chunks: Vec<RealtimeChunkRecord>,
    pub(crate) request_ticks: Vec<usize>,
    pub(crate) executed_actions: Vec<f32>,
    pub(crate) action_dim: Option<usize>,
    pub(crate) ticks: usize,
    pub(crate) startup_ticks: usize,
}

impl RealtimeRecord {
    /// The merged chunks, in arrival order.
    pub fn chunks(&self) -> &[RealtimeChunkRecord] {
        &self.chunks
    }

    /// Every tick that sent a request, failed ones included.
    pub fn request_ticks(&self) -> &[usize] {
        &self.request_ticks
    }

    /// Measured delay of every merged chunk.
    pub fn delays(&self) -> Vec<usize> {
        self.chunks.iter().map(|c| c.delay).collect()
    }

    /// The strategy's horizon of every merged chunk.
    pub fn horizons(&self) -> Vec<usize> {
        self.chunks.iter().map(|c| c.horizon).collect()
    }

    /// Held ticks over the whole rollout.
    pub fn late_ticks(&self) -> usize {
        self.chunks.iter().map(|c| c.late_ticks).sum()
    }

    /// Actions executed from the first chunk on (holds included), one row per
    /// tick, `rows × action_dim` row-major.
    pub fn executed_actions(&self) -> &[f32] {
        &self.executed_actions
    }

    pub fn action_dim(&self) -> Option<usize> {
        self.action_dim
    }

    /// All ticks stepped, startup included.
    pub fn ticks(&self) -> usize {
        self.ticks
    }

    /// Ticks before the first chunk arrived (no action to give).
    pub fn startup_ticks(&self) -> usize {
        self.startup_ticks
    }

    /// Smoothness of the executed actions over the dimensions in `joints`
    /// (see [`crate::metrics`]).
    pub fn smoothness_of(
        &self,
        joints: Range<usize>,
        control_dt: f64,
    ) -> Result<Smoothness, HorizonError> {
        metrics::executed_smoothness(&self.executed_actions, self.action_dim, joints, control_dt)
    }

    /// Record the action of one tick; returns the velocity jump ending at it.
    pub(crate) fn push_action(&mut self, action: &[f32]) -> Option<f64> {
        self.executed_actions.extend_from_slice(action);
        let d = action.len();
        let n = self.executed_actions.len() / d.max(1);
        if d == 0 || n < 3 {
            return None;
        }
        let row = |k: usize| &self.executed_actions[k * d..(k + 1) * d];
        let (x2, x1, x0) = (row(n - 3), row(n - 2), row(n - 1));
        let squared: f64 = (0..d)
            .map(|j| {
                let second = f64::from(x0[j]) - 2.0 * f64::from(x1[j]) + f64::from(x2[j]);
                second * second
            })
            .sum();
        Some(squared.sqrt())
    }
}
