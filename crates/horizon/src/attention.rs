//! Turning captured attention into the row-normalised action matrix `S`.

use crate::error::{HorizonError, WeightLocation};

/// Shape of a captured attention tensor `(layers, heads, actions, keys)`,
/// flattened row-major: the value for `(l, h, i, k)` sits at
/// `((l·heads + h)·actions + i)·keys + k`.
///
/// Only the action-query rows are captured (`actions = p` queries); the key
/// axis holds every key the action tokens attend to, with the **last `p` keys
/// being the action keys** (π0.5 lays keys out as vision, language, actions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CaptureShape {
    pub layers: usize,
    pub heads: usize,
    /// `p`, the prediction horizon (number of action queries and action keys).
    pub actions: usize,
    /// All keys, prefix (vision + language) plus the `p` action keys.
    pub keys: usize,
}

impl CaptureShape {
    /// Number of values a capture of this shape holds, `None` on overflow.
    pub fn len(&self) -> Option<usize> {
        self.layers
            .checked_mul(self.heads)?
            .checked_mul(self.actions)?
            .checked_mul(self.keys)
    }

    /// True when the shape holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == Some(0)
    }

    fn validate(&self, actual: usize) -> Result<(), HorizonError> {
        if self.actions < 2 {
            return Err(HorizonError::HorizonTooShort { p: self.actions });
        }
        if self.layers == 0 || self.heads == 0 {
            return Err(HorizonError::EmptyCapture {
                layers: self.layers,
                heads: self.heads,
            });
        }
        if self.keys < self.actions {
            return Err(HorizonError::TooFewKeys {
                actions: self.actions,
                keys: self.keys,
            });
        }
        let expected = self.len().ok_or(HorizonError::CaptureTooLarge {
            layers: self.layers,
            heads: self.heads,
            actions: self.actions,
            keys: self.keys,
        })?;
        if expected != actual {
            return Err(HorizonError::CaptureLengthMismatch {
                layers: self.layers,
                heads: self.heads,
                actions: self.actions,
                keys: self.keys,
                expected,
                actual,
            });
        }
        Ok(())
    }
}

/// Attention handed to AutoHorizon: either the raw capture of one denoising
/// step or a matrix the engine already reduced to `p×p`.
#[derive(Debug, Clone, PartialEq)]
pub enum Attention {
    /// Raw capture, see [`CaptureShape`] for the layout.
    Capture {
        weights: Vec<f32>,
        shape: CaptureShape,
    },
    /// `p×p` action-query × action-key matrix, row-major. It need not be
    /// row-normalised; rows are normalised here either way.
    Reduced { weights: Vec<f32>, p: usize },
}

impl Attention {
    /// The prediction horizon `p` this attention covers.
    pub fn prediction_horizon(&self) -> usize {
        match self {
            Attention::Capture { shape, .. } => shape.actions,
            Attention::Reduced { p, .. } => *p,
        }
    }

    /// The row-normalised matrix `S` (row-major `p×p`, f64).
    pub fn normalized(&self) -> Result<Vec<f64>, HorizonError> {
        match self {
            Attention::Capture { weights, shape } => reduce_capture(weights, *shape),
            Attention::Reduced { weights, p } => normalize_matrix(weights, *p),
        }
    }
}

/// Average the action-query × action-key block over layers and heads, then
/// divide each row by its sum. Returns `S` row-major, `p×p`, in f64.
///
/// Only the action block is read (and checked for NaN/∞/negatives): for π0.5
/// at `p = 50` that is ~2 % of the capture, and the prefix keys do not enter
/// `S` at all because the normalisation is over action keys only.
pub fn reduce_capture(capture: &[f32], shape: CaptureShape) -> Result<Vec<f64>, HorizonError> {
    shape.validate(capture.len())?;
    let p = shape.actions;
    let first_action_key = shape.keys - p;
    let mut summed = vec![0.0f64; p * p];
    for layer in 0..shape.layers {
        for head in 0..shape.heads {
            let block_start = (layer * shape.heads + head) * p * shape.keys;
            let block = &capture[block_start..block_start + p * shape.keys];
            let action_keys = |query: usize| {
                &block[query * shape.keys + first_action_key..(query + 1) * shape.keys]
            };
            // Validate the block with a branch-free scan first, so the accumulation below
            // stays a tight loop; only a bad block pays for locating the bad weight.
            let all_valid = (0..p).all(|q| {
                action_keys(q)
                    .iter()
                    .fold(true, |ok, &w| ok & (w.is_finite() & (w >= 0.0)))
            });
            if !all_valid {
                for query in 0..p {
                    for (j, &w) in action_keys(query).iter().enumerate() {
                        check_weight(w, || WeightLocation::Capture {
                            layer,
                            head,
                            query,
                            key: first_action_key + j,
                        })?;
                    }
                }
            }
            for query in 0..p {
                let out = &mut summed[query * p..(query + 1) * p];
                for (&w, acc) in action_keys(query).iter().zip(out.iter_mut()) {
                    *acc += f64::from(w);
                }
            }
        }
    }
    // The mean over layers·heads is a constant factor per row, so it cancels
    // in the normalisation; we still divide so `summed` is literally the mean
    // before normalising (keeps the code equal to the paper's description).
    let count = (shape.layers * shape.heads) as f64;
    summed.iter_mut().for_each(|v| *v /= count);
    normalize_rows_in_place(&mut summed, p)?;
    Ok(summed)
}

/// Row-normalise an already-reduced `p×p` matrix (row-major).
pub fn normalize_matrix(matrix: &[f32], p: usize) -> Result<Vec<f64>, HorizonError> {
    if p < 2 {
        return Err(HorizonError::HorizonTooShort { p });
    }
    let expected = p.saturating_mul(p);
    if matrix.len() != expected {
        return Err(HorizonError::MatrixLengthMismatch {
            p,
            expected,
            actual: matrix.len(),
        });
    }
    let mut out = Vec::with_capacity(expected);
    for (index, &w) in matrix.iter().enumerate() {
        check_weight(w, || WeightLocation::Matrix {
            row: index / p,
            col: index % p,
        })?;
        out.push(f64::from(w));
    }
    normalize_rows_in_place(&mut out, p)?;
    Ok(out)
}

fn check_weight(w: f32, location: impl FnOnce() -> WeightLocation) -> Result<(), HorizonError> {
    if !w.is_finite() {
        return Err(HorizonError::NonFiniteWeight {
            location: location(),
            value: w,
        });
    }
    if w < 0.0 {
        return Err(HorizonError::NegativeWeight {
            location: location(),
            value: w,
        });
    }
    Ok(())
}

fn normalize_rows_in_place(matrix: &mut [f64], p: usize) -> Result<(), HorizonError> {
    for (row, values) in matrix.chunks_exact_mut(p).enumerate() {
        let sum: f64 = values.iter().sum();
        // Weights are checked non-negative, so a zero sum means an all-zero row.
        if sum <= 0.0 {
            return Err(HorizonError::ZeroRowSum { row });
        }
        values.iter_mut().for_each(|v| *v /= sum);
    }
    Ok(())
}
