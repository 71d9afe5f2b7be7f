//! One feature's statistics and the arithmetic each producer applies with them.

use std::path::Path;

use serde::Deserialize;

use crate::error::PreprocessError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum NormMode {
    Identity,
    MeanStd,
    MinMax,
    /// q01/q99 -> [-1, 1] (π0.5 default).
    Quantiles,
    /// q10/q90 -> [-1, 1].
    #[serde(rename = "QUANTILE10")]
    Quantile10,
}

impl NormMode {
    /// The two stats the mode needs, as lerobot names them.
    pub(super) fn stat_names(self) -> Option<(&'static str, &'static str)> {
        match self {
            Self::Identity => None,
            Self::MeanStd => Some(("mean", "std")),
            Self::MinMax => Some(("min", "max")),
            Self::Quantiles => Some(("q01", "q99")),
            Self::Quantile10 => Some(("q10", "q90")),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Flavor {
    /// float32 math, eps only where lerobot uses it.
    Lerobot { eps: f32 },
    /// float64 math with openpi's +1e-6, stats may cover fewer dims.
    Openpi,
}

/// Stats for one feature. `a`/`b` are (mean, std), (min, max) or (lo, hi) quantiles.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct FeatureStats {
    pub(super) mode: NormMode,
    pub(super) flavor: Flavor,
    pub(super) a: Vec<f64>,
    pub(super) b: Vec<f64>,
    pub(super) origin: String,
}

impl FeatureStats {
    pub(super) fn normalize(&self, i: usize, x: f32) -> f32 {
        let (a, b) = (self.a[i], self.b[i]);
        match self.flavor {
            Flavor::Lerobot { eps } => {
                let (a, b) = (a as f32, b as f32);
                match self.mode {
                    NormMode::Identity => x,
                    NormMode::MeanStd => (x - a) / (b + eps),
                    _ => {
                        let d = b - a;
                        let d = if d == 0.0 { eps } else { d };
                        2.0 * (x - a) / d - 1.0
                    }
                }
            }
            Flavor::Openpi => {
                let x = x as f64;
                (match self.mode {
                    NormMode::Identity => x,
                    NormMode::MeanStd => (x - a) / (b + 1e-6),
                    _ => (x - a) / (b - a + 1e-6) * 2.0 - 1.0,
                }) as f32
            }
        }
    }

    pub(super) fn unnormalize(&self, i: usize, x: f32) -> f32 {
        if i >= self.a.len() {
            // openpi only: dims beyond the stats pass through (z-score pads std=1, mean=0).
            return match self.mode {
                NormMode::MeanStd => (x as f64 * (1.0 + 1e-6)) as f32,
                _ => x,
            };
        }
        let (a, b) = (self.a[i], self.b[i]);
        match self.flavor {
            Flavor::Lerobot { eps } => {
                let (a, b) = (a as f32, b as f32);
                match self.mode {
                    NormMode::Identity => x,
                    NormMode::MeanStd => x * b + a, // lerobot: no eps on the way back
                    _ => {
                        let d = b - a;
                        let d = if d == 0.0 { eps } else { d };
                        match self.mode {
                            NormMode::MinMax => (x + 1.0) / 2.0 * d + a,
                            _ => (x + 1.0) * d / 2.0 + a,
                        }
                    }
                }
            }
            Flavor::Openpi => {
                (match self.mode {
                    NormMode::Identity => x as f64,
                    NormMode::MeanStd => x as f64 * (b + 1e-6) + a,
                    // numpy: float32 actions + 1.0 stays float32; only the multiply
                    // with the float64 stats promotes.
                    _ => ((x + 1.0) / 2.0) as f64 * (b - a + 1e-6) + a,
                }) as f32
            }
        }
    }
}

pub(super) fn bad(file: &Path, key: &str, reason: impl Into<String>) -> PreprocessError {
    PreprocessError::BadStats {
        file: file.to_path_buf(),
        key: key.to_string(),
        reason: reason.into(),
    }
}

/// A JSON stats file as the serde type `T`; an error names the file and the entry's path.
pub(super) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, PreprocessError> {
    let text = std::fs::read_to_string(path).map_err(|e| bad(path, "-", e.to_string()))?;
    let de = &mut serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let key = if key == "." { "-".to_string() } else { key };
        bad(path, &key, format!("invalid JSON: {}", e.into_inner()))
    })
}
