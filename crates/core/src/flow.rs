//! Flow-matching sampling, written once for every model family: the Euler loop over a
//! [`VelocityField`] with the chosen steps' attention recorded. Each family says how time
//! enters and which way its flow runs; the loop around it is [`integrate`]'s.

use candle_core::{DType, Tensor};

use vla_backbone::{AttentionObserver, NoObserver};

use crate::capture::{Intervention, StepSelection};
use crate::error::{PolicyError, Result};
use crate::rtc::RtcGuide;

/// A model's denoising network over one encoded observation: what differs between families
/// (how time enters, which direction the flow runs, what a captured step records); the Euler
/// loop around it is [`integrate`]'s.
pub trait VelocityField {
    /// What a captured (or attention-edited) step observes.
    type Observer: AttentionObserver;
    /// The model's time input at Euler step `step` of `steps` and the step's increment `dt`
    /// (x ← x + dt·v).
    fn time(&self, step: usize, steps: usize) -> (f64, f64);
    /// The observer of one step: `Some` when the step is captured (`capture`) or the field
    /// edits attention at every step; `None` runs the step unobserved.
    fn observer(&self, capture: bool) -> Option<Self::Observer>;
    /// Where Euler step `step` of `steps` sits for RTC guidance ([`crate::rtc`]): τ (0 = noise,
    /// 1 = actions) and `to_go`, the factor of the field's clean estimate x̂₁ = x_t + to_go·v.
    fn rtc_position(&self, step: usize, steps: usize) -> (f64, f64);
    /// v(x_t, t) for a batch of noisy chunks (B, chunk, action width).
    fn velocity(
        &self,
        x_t: &Tensor,
        t: f64,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor>;
}

/// What [`integrate`] produced: the actions, every step's velocity, and the observers of
/// the captured steps (step index, observer), in step order.
pub struct Trajectory<O> {
    pub actions: Tensor,
    pub velocities: Vec<Tensor>,
    pub captured: Vec<(usize, O)>,
}

/// Euler integration of `field` from `noise` over `steps` steps, observing the `capture` steps,
/// each velocity guided toward `rtc`'s remainder when one is given.
pub fn integrate<F: VelocityField>(
    field: &F,
    noise: &Tensor,
    steps: usize,
    capture: &StepSelection,
    rtc: Option<&RtcGuide>,
) -> Result<Trajectory<F::Observer>> {
    if steps == 0 {
        return Err(PolicyError::Input(
            "the number of denoising steps must be positive".into(),
        ));
    }
    let mut x_t = noise.to_dtype(DType::F32)?;
    let guide = match (rtc, x_t.dims()) {
        (None, _) => None,
        (Some(rtc), &[_, chunk, width]) => rtc.prepare(chunk, width, x_t.device())?,
        (Some(_), dims) => {
            return Err(PolicyError::Input(format!(
                "noise has shape {dims:?}: expected (batch, chunk, action width)"
            )))
        }
    };
    let mut velocities = Vec::with_capacity(steps);
    let mut captured = Vec::new();
    for step in 0..steps {
        let (t, dt) = field.time(step, steps);
        let is_captured = capture.contains(step);
        let v_t = match field.observer(is_captured) {
            Some(mut observer) => {
                let v_t = field.velocity(&x_t, t, &mut observer)?;
                if is_captured {
                    captured.push((step, observer));
                }
                v_t
            }
            None => field.velocity(&x_t, t, &mut NoObserver)?,
        };
        let v_t = match &guide {
            Some(guide) => {
                let (tau, to_go) = field.rtc_position(step, steps);
                guide.guide(&x_t, &v_t, tau, to_go)?
            }
            None => v_t,
        };
        x_t = (x_t + (&v_t * dt)?)?;
        velocities.push(v_t);
    }
    Ok(Trajectory {
        actions: x_t,
        velocities,
        captured,
    })
}

#[derive(Debug, Clone, Default)]
pub struct SampleOptions {
    /// Denoising steps; `None` takes the checkpoint's `num_inference_steps`.
    pub num_steps: Option<usize>,
    pub capture: StepSelection,
    pub intervention: Option<Intervention>,
    /// Real-time chunking: guide the chunk toward the previous chunk's remainder.
    pub rtc: Option<RtcGuide>,
}
