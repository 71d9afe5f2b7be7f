//! Synthetic attention matrices with the structure the paper describes
//! ("radial action sinks", §3.3, Fig. 3): strong first and last key columns,
//! a diagonal band of attention to neighbouring actions that decays with
//! temporal distance, and a low plateau everywhere else. Used by the tests and
//! handy for exercising a controller without a model.

use crate::attention::CaptureShape;
use crate::error::HorizonError;
use crate::rng::SplitMix64;

/// A `p×p` row-major matrix (rows not normalised):
///
/// `W[i,j] = plateau_level + band(i,j) + sink_strength·([j = 0] + [j = p−1])`
///
/// with `band(i,j) = exp(−|i−j| / band_width) / Σ_j' exp(−|i−j'| / band_width)`.
///
/// The band carries unit mass in every row, so changing `band_width` only moves
/// where a row looks (how far ahead and behind it attends), not how much weight
/// the band has against the sinks and the plateau. Wider band = each action
/// attends further along the chunk.
pub fn radial_sink(
    p: usize,
    band_width: f64,
    sink_strength: f64,
    plateau_level: f64,
) -> Result<Vec<f32>, HorizonError> {
    if p < 2 {
        return Err(HorizonError::HorizonTooShort { p });
    }
    if !(band_width.is_finite() && band_width > 0.0) {
        return Err(HorizonError::InvalidParameter {
            strategy: "synthetic::radial_sink",
            needs: "a positive, finite band_width",
        });
    }
    if !(sink_strength.is_finite()
        && sink_strength >= 0.0
        && plateau_level.is_finite()
        && plateau_level >= 0.0)
    {
        return Err(HorizonError::InvalidParameter {
            strategy: "synthetic::radial_sink",
            needs: "finite, non-negative sink_strength and plateau_level",
        });
    }
    let mut matrix = Vec::with_capacity(p * p);
    for i in 0..p {
        let band: Vec<f64> = (0..p)
            .map(|j| (-(i.abs_diff(j) as f64) / band_width).exp())
            .collect();
        let band_mass: f64 = band.iter().sum();
        for (j, b) in band.iter().enumerate() {
            let sink = if j == 0 || j == p - 1 {
                sink_strength
            } else {
                0.0
            };
            matrix.push((plateau_level + b / band_mass + sink) as f32);
        }
    }
    Ok(matrix)
}

/// Wrap a `p×p` matrix into a full capture `(layers, heads, p, prefix_keys + p)`.
///
/// Each `(layer, head, query)` row is the matrix row times a random power of
/// two in `[1/4, 4]`, and the `prefix_keys` vision/language keys get random
/// weights in `[0, 1)`. Row `i` of the layer/head mean is therefore
/// proportional to row `i` of `matrix`, so the capture reduces to the same `S`
/// (powers of two keep the scaling itself exact in floating point).
pub fn embed_in_capture(
    matrix: &[f32],
    p: usize,
    layers: usize,
    heads: usize,
    prefix_keys: usize,
    seed: u64,
) -> Result<(Vec<f32>, CaptureShape), HorizonError> {
    let expected = p.saturating_mul(p);
    if matrix.len() != expected {
        return Err(HorizonError::MatrixLengthMismatch {
            p,
            expected,
            actual: matrix.len(),
        });
    }
    let shape = CaptureShape {
        layers,
        heads,
        actions: p,
        keys: prefix_keys + p,
    };
    let mut rng = SplitMix64::new(seed);
    let mut capture = Vec::with_capacity(shape.len().unwrap_or(0));
    for _ in 0..layers * heads {
        for row in matrix.chunks_exact(p) {
            let scale = [0.25f32, 0.5, 1.0, 2.0, 4.0][rng.below(5) as usize];
            capture.extend((0..prefix_keys).map(|_| rng.unit_f64() as f32));
            capture.extend(row.iter().map(|&w| w * scale));
        }
    }
    Ok((capture, shape))
}
