//! Algorithm 1 of the paper (AutoHorizon), on a row-normalised `p×p` matrix.

use crate::attention::{normalize_matrix, reduce_capture, CaptureShape};
use crate::error::HorizonError;
use crate::quantile::quantile_linear;

/// The three settings of AutoHorizon.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutoHorizonConfig {
    /// Entropy quantile `q` in `[0, 1]`; rows with `H ≤ Q_q(H)` are kept.
    pub quantile: f64,
    /// Plateau threshold `τ`; rows with `Δμ < τ` form `P`.
    pub threshold: f64,
    /// 0-based denoising (sampling) step whose attention is captured.
    pub capture_step: usize,
}

impl AutoHorizonConfig {
    /// Paper default `q = 0.9`.
    pub const DEFAULT_QUANTILE: f64 = 0.9;
    /// Paper default `τ = 0.3`.
    pub const DEFAULT_THRESHOLD: f64 = 0.3;
    /// The third denoising step (0-based index 2).
    pub const DEFAULT_CAPTURE_STEP: usize = 2;

    /// Check `q ∈ [0, 1]` and `τ` finite.
    pub fn validate(&self) -> Result<(), HorizonError> {
        if !(0.0..=1.0).contains(&self.quantile) {
            return Err(HorizonError::QuantileOutOfRange { q: self.quantile });
        }
        if !self.threshold.is_finite() {
            return Err(HorizonError::NonFiniteThreshold {
                tau: self.threshold,
            });
        }
        Ok(())
    }
}

impl Default for AutoHorizonConfig {
    fn default() -> Self {
        Self {
            quantile: Self::DEFAULT_QUANTILE,
            threshold: Self::DEFAULT_THRESHOLD,
            capture_step: Self::DEFAULT_CAPTURE_STEP,
        }
    }
}

/// The result of Alg. 1 plus the intermediate quantities that are free to keep.
#[derive(Debug, Clone, PartialEq)]
pub struct HorizonEstimate {
    /// The execution horizon `N ∈ [1, p]`.
    pub horizon: usize,
    /// Forward horizon `N_f`.
    pub forward: usize,
    /// Backward horizon `N_b` (from the reversed matrix).
    pub backward: usize,
    /// Row entropies `H[i]`, normalised by `log p` (so in `[0, 1]`).
    pub entropy: Vec<f64>,
    /// `Q_q(H)`: rows with `H[i] ≤` this are the low-entropy set `R`.
    pub entropy_threshold: f64,
    /// Forward soft pointer `μ[i]` (running maximum of the expected key).
    pub forward_mu: Vec<f64>,
    /// Backward soft pointer, indexed in the reversed matrix's row order.
    pub backward_mu: Vec<f64>,
    /// `min(R ∩ P)` of the forward pass; `None` when the set is empty.
    pub forward_turning_row: Option<usize>,
    /// `min(R̃ ∩ P̃)` of the backward pass, in reversed row order.
    pub backward_turning_row: Option<usize>,
}

impl HorizonEstimate {
    /// `p`, the prediction horizon the estimate was made for.
    pub fn prediction_horizon(&self) -> usize {
        self.entropy.len()
    }
}

/// Alg. 1 on a raw capture (see [`CaptureShape`] for the layout).
pub fn autohorizon_from_capture(
    capture: &[f32],
    shape: CaptureShape,
    config: &AutoHorizonConfig,
) -> Result<HorizonEstimate, HorizonError> {
    config.validate()?;
    let s = reduce_capture(capture, shape)?;
    Ok(estimate_normalized(&s, shape.actions, config))
}

/// Alg. 1 on an already-reduced `p×p` matrix (rows are normalised here).
pub fn autohorizon_from_matrix(
    matrix: &[f32],
    p: usize,
    config: &AutoHorizonConfig,
) -> Result<HorizonEstimate, HorizonError> {
    config.validate()?;
    let s = normalize_matrix(matrix, p)?;
    Ok(estimate_normalized(&s, p, config))
}

/// Alg. 1 on a matrix the caller guarantees is `p×p`, `p ≥ 2`, row-normalised,
/// finite and non-negative; `config` must be valid.
pub(crate) fn estimate_normalized(
    s: &[f64],
    p: usize,
    config: &AutoHorizonConfig,
) -> HorizonEstimate {
    debug_assert_eq!(s.len(), p * p);

    // Steps 1–2: entropy and the low-entropy set R, computed once on S.
    let entropy: Vec<f64> = s
        .chunks_exact(p)
        .map(|row| normalized_entropy(row, p))
        .collect();
    let entropy_threshold = quantile_linear(&entropy, config.quantile)
        .expect("entropies are finite and q was validated");
    let low_entropy: Vec<bool> = entropy.iter().map(|&h| h <= entropy_threshold).collect();

    // Steps 3–6 forward.
    let forward = soft_pointer_pass(s, p, &low_entropy, config.threshold);

    // Steps 3–6 on S̃[i,j] = S[p−1−i, p−1−j], which for a row-major matrix is
    // simply the flat vector reversed. Row i of S̃ is row p−1−i of S with its
    // keys mirrored, so it has the same entropy: R̃ is R mirrored.
    let reversed: Vec<f64> = s.iter().rev().copied().collect();
    let low_entropy_reversed: Vec<bool> = low_entropy.iter().rev().copied().collect();
    let backward = soft_pointer_pass(&reversed, p, &low_entropy_reversed, config.threshold);

    let horizon = if forward.horizon + backward.horizon >= p {
        p
    } else {
        forward.horizon
    };

    HorizonEstimate {
        horizon,
        forward: forward.horizon,
        backward: backward.horizon,
        entropy,
        entropy_threshold,
        forward_mu: forward.mu,
        backward_mu: backward.mu,
        forward_turning_row: forward.turning_row,
        backward_turning_row: backward.turning_row,
    }
}

/// `H = −(1/log p)·Σ_j S_j log S_j`, with `0·log 0 = 0` (its limit).
fn normalized_entropy(row: &[f64], p: usize) -> f64 {
    let nats: f64 = row.iter().filter(|&&v| v > 0.0).map(|&v| -v * v.ln()).sum();
    nats / (p as f64).ln()
}

struct PassOutcome {
    mu: Vec<f64>,
    turning_row: Option<usize>,
    horizon: usize,
}

/// One soft-pointer traversal (Alg. 1 steps 3–6).
fn soft_pointer_pass(s: &[f64], p: usize, low_entropy: &[bool], tau: f64) -> PassOutcome {
    // μ[i] = max(Σ_j j·S[i,j], max_{k<i} μ[k]) — the running max keeps the
    // pointer from jumping backwards.
    let mut mu = Vec::with_capacity(p);
    let mut running_max = f64::NEG_INFINITY;
    for row in s.chunks_exact(p) {
        let expected_key: f64 = row.iter().enumerate().map(|(j, &v)| j as f64 * v).sum();
        running_max = running_max.max(expected_key);
        mu.push(running_max);
    }

    // Δμ is only defined from row 1 on (np.diff drops row 0), so row 0 is never
    // in P; P uses a strict `<` as written in Eq. (7).
    let turning_row = (1..p).find(|&i| low_entropy[i] && mu[i] - mu[i - 1] < tau);
    let horizon = match turning_row {
        Some(i) => horizon_from_pointer(mu[i], p),
        // No turning point: the attention keeps advancing across the whole
        // chunk, so nothing marks a predictive limit before its end.
        None => p,
    };
    PassOutcome {
        mu,
        turning_row,
        horizon,
    }
}

/// `⌊μ⌋ + 1`, clamped to `[1, p]`. For a normalised row `0 ≤ μ ≤ p − 1`, so the
/// clamp only guards against rounding; it is kept so no input can yield a
/// horizon outside the chunk.
fn horizon_from_pointer(mu: f64, p: usize) -> usize {
    let n = mu.floor() + 1.0;
    if n.is_nan() || n < 1.0 {
        1
    } else if n >= p as f64 {
        p
    } else {
        n as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pointer_to_horizon_floors_and_adds_one() {
        // ⌊2.0⌋+1 = 3, ⌊2.999⌋+1 = 3, ⌊0.0⌋+1 = 1
        assert_eq!(horizon_from_pointer(2.0, 5), 3);
        assert_eq!(horizon_from_pointer(2.999, 5), 3);
        assert_eq!(horizon_from_pointer(0.0, 5), 1);
        // μ = p − 1 = 4 → 5 = p, the largest unclamped value.
        assert_eq!(horizon_from_pointer(4.0, 5), 5);
    }

    #[test]
    fn pointer_to_horizon_clamps_out_of_range_values() {
        // ⌊7.3⌋+1 = 8 > p = 5 → clamped to 5
        assert_eq!(horizon_from_pointer(7.3, 5), 5);
        // ⌊−3.5⌋+1 = −3 < 1 → clamped to 1
        assert_eq!(horizon_from_pointer(-3.5, 5), 1);
        assert_eq!(horizon_from_pointer(f64::NAN, 5), 1);
        assert_eq!(horizon_from_pointer(f64::INFINITY, 5), 5);
    }

    #[test]
    fn entropy_of_known_rows() {
        // one-hot → 0; two halves over p = 4 → ln2/ln4 = 0.5; uniform → 1
        assert_eq!(normalized_entropy(&[0.0, 1.0, 0.0, 0.0], 4), 0.0);
        assert!((normalized_entropy(&[0.5, 0.5, 0.0, 0.0], 4) - 0.5).abs() < 1e-15);
        assert!((normalized_entropy(&[0.25; 4], 4) - 1.0).abs() < 1e-15);
    }
}
