//! Real-time chunking (RTC) guidance, as lerobot 0.6.1 computes it (`policies/rtc/
//! modeling_rtc.py`, `RTCProcessor.denoise_step`; docs/rtc-lerobot.md has the equations and
//! line numbers): while a robot executes the previous chunk, the next one is denoised so that
//! its first actions continue what is already committed.
//!
//! At every Euler step, with τ the flow position (0 = noise, 1 = actions) and x̂₁ the field's
//! one-step estimate of the clean chunk,
//!
//! ```text
//! e  = w ⊙ (R − x̂₁)            R: the remainder, zero-padded to (chunk, action width)
//! g  = min(β, (1−τ)/τ · ((1−τ)² + τ²)/(1−τ)²)      (β at τ = 0)
//! v' = v − g·e                  (π0.5, whose flow runs from t = 1 to 0; + on a forward flow)
//! ```
//!
//! What lerobot really computes, and so what this computes: the correction is the weighted
//! error `e` itself. lerobot takes `autograd.grad(x̂₁, x_t, e)` with `v` computed before `x_t`
//! requires grad, so the Jacobian is the identity — no vector-Jacobian product through the
//! model (which the RTC paper takes). The prefix weights `w` follow the schedule over the
//! first `min(delay, H)` rows and the ramp to H, where H is the execution horizon clamped to
//! the remainder's length. The remainder's padding columns are pulled toward zero like any
//! other, as in lerobot.
//!
//! Each family says where a step sits on its flow ([`crate::VelocityField::rtc_position`]):
//! π0.5 runs t from 1 to 0 (τ = 1 − t, x̂₁ = x_t − t·v, dt < 0, so lerobot's v − g·e moves x
//! toward R); GR00T runs t from 0 to 1 (τ = t, x̂₁ = x_t + (1 − t)·v, dt > 0, so the same pull
//! is v + g·e: the sign follows the flow's direction). lerobot has no RTC for GR00T N1.5; the
//! guidance on its flow is ours, checked by its identities (tests/rtc.rs of vla-groot), not by
//! parity.

use std::str::FromStr;

use candle_core::{DType, Device, Tensor};

use crate::error::{PolicyError, Result};

/// lerobot's `RTCAttentionSchedule`: how the guidance weight falls over the remainder's rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Schedule {
    /// 1 on the first `delay` rows, 0 after.
    Zeros,
    /// 1 on the first H rows (the delay plays no part).
    Ones,
    /// 1 on the first `delay` rows, then a straight ramp down to 0 at H (lerobot's default).
    #[default]
    Linear,
    /// The linear ramp l bent to l·(eˡ − 1)/(e − 1).
    Exp,
}

impl FromStr for Schedule {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "zeros" => Ok(Schedule::Zeros),
            "ones" => Ok(Schedule::Ones),
            "linear" => Ok(Schedule::Linear),
            "exp" => Ok(Schedule::Exp),
            _ => Err(format!(
                "unknown RTC schedule `{}` (use zeros, ones, linear or exp)",
                vla_text::escape_controls(s)
            )),
        }
    }
}

impl std::fmt::Display for Schedule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Schedule::Zeros => "zeros",
            Schedule::Ones => "ones",
            Schedule::Linear => "linear",
            Schedule::Exp => "exp",
        })
    }
}

/// lerobot's `RTCConfig` defaults: `execution_horizon = 10`, `max_guidance_weight = 10.0`,
/// linear schedule.
pub const DEFAULT_EXECUTION_HORIZON: usize = 10;
pub const DEFAULT_MAX_GUIDANCE_WEIGHT: f64 = 10.0;

/// How the guidance is shaped; [`Default`] is lerobot's `RTCConfig`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RtcSettings {
    /// lerobot's `execution_horizon` (clamped to the remainder's rows).
    pub execution_horizon: usize,
    pub schedule: Schedule,
    /// β, the cap on the guidance weight.
    pub max_guidance_weight: f64,
}

impl Default for RtcSettings {
    fn default() -> Self {
        Self {
            execution_horizon: DEFAULT_EXECUTION_HORIZON,
            schedule: Schedule::default(),
            max_guidance_weight: DEFAULT_MAX_GUIDANCE_WEIGHT,
        }
    }
}

/// The previous chunk's unexecuted remainder and how to guide the next chunk toward it.
#[derive(Debug, Clone)]
pub struct RtcGuide {
    /// (rows, width) f32 in the model's normalised action space; rows ≤ chunk, width ≤ the
    /// action width (narrower rows are zero-padded, as lerobot pads them). Shared by every
    /// sample of a batch.
    pub remainder: Tensor,
    /// Actions that will have been executed by the time the new chunk arrives.
    pub delay: usize,
    pub settings: RtcSettings,
}

impl RtcGuide {
    /// A guide with lerobot's default settings.
    pub fn new(remainder: Tensor, delay: usize) -> Self {
        Self {
            remainder,
            delay,
            settings: RtcSettings::default(),
        }
    }

    /// The remainder padded to (1, chunk, width) and the row weights (1, chunk, 1), checked;
    /// `None` when every weight is zero (the guidance then changes nothing, and skipping it
    /// keeps the chunk bit-identical to an unguided one).
    pub(crate) fn prepare(
        &self,
        chunk: usize,
        width: usize,
        device: &Device,
    ) -> Result<Option<Prepared>> {
        let (rows, cols) = match self.remainder.dims() {
            [rows, cols] => (*rows, *cols),
            dims => {
                return Err(PolicyError::Input(format!(
                    "the RTC remainder has shape {dims:?}: expected (rows, action width)"
                )))
            }
        };
        if rows > chunk || cols > width {
            return Err(PolicyError::Input(format!(
                "the RTC remainder is {rows} × {cols}: at most the chunk ({chunk}) rows and the \
                 model's action width ({width}) columns"
            )));
        }
        if !self.settings.max_guidance_weight.is_finite() || self.settings.max_guidance_weight < 0.0
        {
            return Err(PolicyError::Input(format!(
                "the RTC guidance cap must be a finite number ≥ 0, got {}",
                self.settings.max_guidance_weight
            )));
        }
        let values = self.remainder.to_dtype(DType::F32)?.flatten_all()?;
        let values = values.to_vec1::<f32>()?;
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::Input(format!(
                "the RTC remainder holds a non-finite value at row {}, column {}",
                i / cols.max(1),
                i % cols.max(1)
            )));
        }
        let horizon = self.settings.execution_horizon.min(rows);
        let weights = prefix_weights(self.delay, horizon, chunk, self.settings.schedule);
        if weights.iter().all(|&w| w == 0.0) {
            return Ok(None);
        }
        let mut padded = vec![0f32; chunk * width];
        for (r, row) in values.chunks_exact(cols.max(1)).enumerate().take(rows) {
            padded[r * width..r * width + cols].copy_from_slice(&row[..cols]);
        }
        Ok(Some(Prepared {
            remainder: Tensor::from_vec(padded, (1, chunk, width), device)?,
            weights: Tensor::from_vec(weights, (1, chunk, 1), device)?,
            max_guidance_weight: self.settings.max_guidance_weight as f32,
        }))
    }
}

/// A guide laid out for one chunk shape.
pub(crate) struct Prepared {
    remainder: Tensor,
    weights: Tensor,
    max_guidance_weight: f32,
}

impl Prepared {
    /// v' = v + σ·g·w⊙(R − x̂₁) with x̂₁ = x_t + to_go·v and σ the sign of `to_go` (the
    /// direction the flow runs), in f32 as lerobot rounds it. π0.5 (σ = −1) is lerobot's
    /// `v − g·e`; on a flow that runs forward in time (GR00T) the same pull toward R needs
    /// `+`, as in the RTC paper.
    pub(crate) fn guide(&self, x_t: &Tensor, v: &Tensor, tau: f64, to_go: f64) -> Result<Tensor> {
        let x1 = (x_t + (v * to_go)?)?;
        let error = self
            .remainder
            .broadcast_sub(&x1)?
            .broadcast_mul(&self.weights)?;
        let g = guidance_weight(tau, self.max_guidance_weight) as f64;
        Ok((v + (error * (to_go.signum() * g))?)?)
    }
}

/// lerobot's `get_prefix_weights(start = delay, end = horizon, total = chunk)`, in f32 as
/// torch computes it (its `linspace` counts the second half back from the end).
pub fn prefix_weights(delay: usize, horizon: usize, chunk: usize, schedule: Schedule) -> Vec<f32> {
    let horizon = horizon.min(chunk);
    let start = delay.min(horizon);
    let mut weights = vec![0f32; chunk];
    match schedule {
        Schedule::Zeros => weights[..start].fill(1.0),
        Schedule::Ones => weights[..horizon].fill(1.0),
        Schedule::Linear | Schedule::Exp => {
            weights[..start].fill(1.0);
            // torch.linspace(1, 0, H − s + 2)[1:-1]: the ramp strictly between 1 and 0.
            let ramp = torch_linspace(1.0, 0.0, horizon - start + 2);
            // Only the ramp is bent; the leading ones stay ones. (e − 1) is rounded to f32 from
            // the double, as torch rounds a Python scalar.
            let e_minus_1 = (std::f64::consts::E - 1.0) as f32;
            for (w, &l) in weights[start..horizon].iter_mut().zip(&ramp[1..]) {
                *w = match schedule {
                    Schedule::Exp => l * (l.exp_m1() / e_minus_1),
                    _ => l,
                };
            }
        }
    }
    weights
}

/// `torch.linspace(start, end, n)` in f32: step (end − start)/(n − 1), the first half counted
/// from `start`, the second back from `end`.
fn torch_linspace(start: f32, end: f32, n: usize) -> Vec<f32> {
    if n == 1 {
        return vec![start];
    }
    let step = (end - start) / (n - 1) as f32;
    let half = n / 2;
    (0..n)
        .map(|i| {
            if i < half {
                start + step * i as f32
            } else {
                end - step * (n - 1 - i) as f32
            }
        })
        .collect()
}

/// lerobot's guidance weight at flow position τ (0 = noise), capped at β, in f32 (τ arrives as
/// a double and is rounded, as `torch.as_tensor(tau)` does): β where (1−τ)/τ is infinite, 0
/// where the formula is NaN (`nan_to_num`'s default).
pub fn guidance_weight(tau: f64, max_guidance_weight: f32) -> f32 {
    let tau = tau as f32;
    let one_minus = 1.0 - tau;
    let squared = one_minus * one_minus;
    let inv_r2 = (squared + tau * tau) / squared;
    let c = nan_to_num(one_minus / tau, max_guidance_weight);
    nan_to_num(c * inv_r2, max_guidance_weight).min(max_guidance_weight)
}

/// `torch.nan_to_num(x, posinf = big)`: NaN → 0, +∞ → big, −∞ → f32's lowest.
fn nan_to_num(x: f32, big: f32) -> f32 {
    if x.is_nan() {
        0.0
    } else if x == f32::INFINITY {
        big
    } else if x == f32::NEG_INFINITY {
        f32::MIN
    } else {
        x
    }
}
