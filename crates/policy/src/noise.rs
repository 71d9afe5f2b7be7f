//! Reproducible flow-matching noise: standard normal draws from a seeded generator.

use autohorizon::rng::SplitMix64;
use candle_core::{Device, Tensor};

use crate::error::Result;

/// (batch, chunk, action_dim) standard normal values, the same for the same seed on every
/// machine (Box–Muller over SplitMix64).
pub fn standard_normal(seed: u64, shape: (usize, usize, usize), device: &Device) -> Result<Tensor> {
    let mut rng = SplitMix64::new(seed);
    let n = shape.0 * shape.1 * shape.2;
    let mut values = Vec::with_capacity(n + 1);
    while values.len() < n {
        // 1 − u keeps the logarithm finite.
        let u1 = 1.0 - rng.unit_f64();
        let u2 = rng.unit_f64();
        let radius = (-2.0 * u1.ln()).sqrt();
        let angle = 2.0 * std::f64::consts::PI * u2;
        values.push((radius * angle.cos()) as f32);
        values.push((radius * angle.sin()) as f32);
    }
    values.truncate(n);
    Ok(Tensor::from_vec(values, shape, device)?)
}
