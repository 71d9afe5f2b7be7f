//! Reproducible flow-matching noise: standard normal draws from a seeded generator, the same
//! for the same seed on every machine and in every release (replies of `vla serve` name their
//! seed so that `vla infer --seed` reproduces them).

use candle_core::{Device, Tensor};

use crate::error::Result;

/// (batch, chunk, action_dim) standard normal values (Box–Muller over SplitMix64).
pub fn standard_normal(seed: u64, shape: (usize, usize, usize), device: &Device) -> Result<Tensor> {
    let n = shape.0 * shape.1 * shape.2;
    Ok(Tensor::from_vec(
        standard_normal_values(seed, n),
        shape,
        device,
    )?)
}

/// Noise for `shape.0` chunks: the given rows first (a caller's noise, K × chunk × width), then
/// seeded draws for the chunks it did not give — `vla infer --noise`'s rule, for every caller.
pub fn complete(
    given: Option<Tensor>,
    seed: u64,
    shape: (usize, usize, usize),
    device: &Device,
) -> Result<Tensor> {
    let samples = shape.0;
    let seeded = standard_normal(seed, shape, device)?;
    Ok(match given {
        None => seeded,
        Some(given) if given.dims()[0] >= samples => given.narrow(0, 0, samples)?,
        Some(given) => {
            let rows = given.dims()[0];
            Tensor::cat(&[given, seeded.narrow(0, rows, samples - rows)?], 0)?
        }
    })
}

/// `n` standard normal values: pairs of Box–Muller draws from SplitMix64's uniforms.
pub fn standard_normal_values(seed: u64, n: usize) -> Vec<f32> {
    let mut rng = SplitMix64 { state: seed };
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
    values
}

/// SplitMix64 (Steele, Lea & Flood 2014): the generator behind the noise, kept here so that
/// the model's draws never change with another crate's.
struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` from the top 53 bits.
    fn unit_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64's published first outputs for seed 0 (the reference C code's).
    #[test]
    fn splitmix64_gives_the_reference_sequence() {
        let mut rng = SplitMix64 { state: 0 };
        let got: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(
            got,
            [
                0xE220_A839_7B1D_CDAF,
                0x6E78_9E6A_A1B9_65F4,
                0x06C4_5D18_8009_454F
            ]
        );
    }

    /// The first draws of seeds 0 and 7, pinned: a change here changes every reply a served
    /// seed reproduces.
    #[test]
    fn the_first_draws_are_pinned() {
        let seed0 = standard_normal_values(0, 4);
        let seed7 = standard_normal_values(7, 3);
        assert_eq!(seed0, PINNED_SEED0);
        assert_eq!(seed7, PINNED_SEED7);
    }

    /// Printed by the generator as it was before it moved into this crate (commit b6c22f6,
    /// where it drew from autohorizon's SplitMix64).
    const PINNED_SEED0: [f32; 4] = [-1.8839084, 0.86450684, 0.22760794, -0.042112686];
    const PINNED_SEED7: [f32; 3] = [0.9884743, 0.104656644, -1.8642558];
}
