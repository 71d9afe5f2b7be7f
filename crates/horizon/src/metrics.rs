//! Rollout metrics: the smoothness measure of the supplement.
//!
//! The supplement ("Smoothness Analysis") plots the **joint velocity norm over
//! time**. We compute it from the executed action sequence, treating actions as
//! joint positions sampled every `control_dt` seconds:
//!
//! `v[t] = (a[t+1] − a[t]) / control_dt`, `n[t] = ‖v[t]‖₂`, for `t = 0 … T−2`.
//!
//! The paper only shows the curve; the scalar summaries in [`Smoothness`]
//! (mean and largest jump of `n` between consecutive ticks) are ours, so that
//! "smoother velocity transitions" can be compared as numbers.

use std::ops::Range;

use crate::error::HorizonError;

/// Joint velocity norms and two summaries of how abruptly they change.
#[derive(Debug, Clone, PartialEq)]
pub struct Smoothness {
    /// `n[t] = ‖(a[t+1] − a[t]) / control_dt‖₂`, one per consecutive pair.
    pub velocity_norms: Vec<f64>,
    /// Mean of `n[t]` (0 when there are no pairs).
    pub mean_velocity_norm: f64,
    /// Mean of `|n[t+1] − n[t]|` (0 with fewer than two norms).
    pub mean_norm_jump: f64,
    /// Largest `|n[t+1] − n[t]|` (0 with fewer than two norms).
    pub max_norm_jump: f64,
}

/// Joint velocity norms of an executed action sequence (`T×d`, row-major),
/// using only the action dimensions in `joints` (e.g. leave out a gripper).
pub fn joint_velocity_norms(
    actions: &[f32],
    action_dim: usize,
    joints: Range<usize>,
    control_dt: f64,
) -> Result<Vec<f64>, HorizonError> {
    if !(control_dt.is_finite() && control_dt > 0.0) {
        return Err(HorizonError::InvalidControlDt { control_dt });
    }
    if action_dim == 0 || !actions.len().is_multiple_of(action_dim) {
        return Err(HorizonError::ActionSequenceShape {
            len: actions.len(),
            action_dim,
        });
    }
    if joints.start > joints.end || joints.end > action_dim {
        return Err(HorizonError::JointRangeOutOfBounds {
            start: joints.start,
            end: joints.end,
            action_dim,
        });
    }
    let rows: Vec<&[f32]> = actions.chunks_exact(action_dim).collect();
    Ok(rows
        .windows(2)
        .map(|pair| {
            pair[0][joints.clone()]
                .iter()
                .zip(&pair[1][joints.clone()])
                .map(|(&a, &b)| ((f64::from(b) - f64::from(a)) / control_dt).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect())
}

/// [`smoothness`] of what a runner executed: `action_dim` is `None` before any action ran (an
/// empty record).
pub fn executed_smoothness(
    executed: &[f32],
    action_dim: Option<usize>,
    joints: Range<usize>,
    control_dt: f64,
) -> Result<Smoothness, HorizonError> {
    match action_dim {
        None => smoothness(&[], 1, 0..0, control_dt),
        Some(d) => smoothness(executed, d, joints, control_dt),
    }
}

/// [`joint_velocity_norms`] plus the summaries of [`Smoothness`].
pub fn smoothness(
    actions: &[f32],
    action_dim: usize,
    joints: Range<usize>,
    control_dt: f64,
) -> Result<Smoothness, HorizonError> {
    let velocity_norms = joint_velocity_norms(actions, action_dim, joints, control_dt)?;
    let mean = |xs: &[f64]| {
        if xs.is_empty() {
            0.0
        } else {
            xs.iter().sum::<f64>() / xs.len() as f64
        }
    };
    let jumps: Vec<f64> = velocity_norms
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .collect();
    Ok(Smoothness {
        mean_velocity_norm: mean(&velocity_norms),
        mean_norm_jump: mean(&jumps),
        max_norm_jump: jumps.iter().copied().fold(0.0, f64::max),
        velocity_norms,
    })
}
