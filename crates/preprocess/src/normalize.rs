//! State normalisation / action un-normalisation from checkpoint stats.
//!
//! Two on-disk sources, tried in this order in the checkpoint directory:
//! 1. lerobot 0.6.1 processors: `policy_preprocessor.json` (step
//!    `normalizer_processor`) and `policy_postprocessor.json` (step
//!    `unnormalizer_processor`), each naming a `state_file` safetensors with
//!    tensors `<feature>.<stat>` (e.g. `observation.state.q01`, `action.q99`).
//!    Math as `_NormalizationMixin._apply_transform`, in float32.
//! 2. openpi `norm_stats.json` (`{"norm_stats": {"state": {...}, "actions": {...}}}`,
//!    also looked up as `assets/*/norm_stats.json`). Math as openpi
//!    `transforms.Normalize/Unnormalize` (eps 1e-6, float64 numpy math).
//!
//! No stats at all: identity plus a warning, so a demo checkpoint still runs.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::error::{PreprocessError, Result, Warning};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NormMode {
    Identity,
    MeanStd,
    MinMax,
    /// q01/q99 -> [-1, 1] (π0.5 default).
    Quantiles,
    /// q10/q90 -> [-1, 1].
    Quantile10,
}

impl NormMode {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "IDENTITY" => Self::Identity,
            "MEAN_STD" => Self::MeanStd,
            "MIN_MAX" => Self::MinMax,
            "QUANTILES" => Self::Quantiles,
            "QUANTILE10" => Self::Quantile10,
            _ => return None,
        })
    }

    /// The two stats the mode needs, as lerobot names them.
    fn stat_names(self) -> Option<(&'static str, &'static str)> {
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
enum Flavor {
    /// float32 math, eps only where lerobot uses it.
    Lerobot { eps: f32 },
    /// float64 math with openpi's +1e-6, stats may cover fewer dims.
    Openpi,
}

/// Stats for one feature. `a`/`b` are (mean, std), (min, max) or (lo, hi) quantiles.
#[derive(Debug, Clone, PartialEq)]
struct FeatureStats {
    mode: NormMode,
    flavor: Flavor,
    a: Vec<f64>,
    b: Vec<f64>,
    origin: String,
}

impl FeatureStats {
    fn normalize(&self, i: usize, x: f32) -> f32 {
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

    fn unnormalize(&self, i: usize, x: f32) -> f32 {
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

/// Checkpoint normalisation for the state input and the action output.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalizer {
    state: Option<FeatureStats>,
    action: Option<FeatureStats>,
}

fn bad(file: &Path, key: &str, reason: impl Into<String>) -> PreprocessError {
    PreprocessError::BadStats {
        file: file.to_path_buf(),
        key: key.to_string(),
        reason: reason.into(),
    }
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| bad(path, "-", e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| bad(path, "-", format!("invalid JSON: {e}")))
}

impl Normalizer {
    /// No-op normaliser (no stats).
    pub fn identity() -> Self {
        Self {
            state: None,
            action: None,
        }
    }

    /// Find and load stats in `checkpoint_dir` (lerobot processors first, then openpi).
    /// Warnings (e.g. "no stats, identity") are for the caller to print.
    pub fn load(checkpoint_dir: impl AsRef<Path>) -> Result<(Self, Vec<Warning>)> {
        let dir = checkpoint_dir.as_ref();
        let pre = dir.join("policy_preprocessor.json");
        if pre.is_file() {
            return Self::load_lerobot(dir);
        }
        if let Some(p) = find_openpi_stats(dir) {
            // π0.5 (openpi's pi05 model type) uses quantile normalisation.
            return Ok((Self::load_openpi(&p, NormMode::Quantiles)?, Vec::new()));
        }
        let w = Warning(format!(
            "no normalisation stats in {} (no policy_preprocessor.json or norm_stats.json): \
             state and actions pass through unnormalised",
            dir.display()
        ));
        Ok((Self::identity(), vec![w]))
    }

    /// openpi `norm_stats.json`; `mode` is Quantiles for π0.5, MeanStd for π0.
    pub fn load_openpi(path: impl AsRef<Path>, mode: NormMode) -> Result<Self> {
        let path = path.as_ref();
        let root = read_json(path)?;
        let ns = root
            .get("norm_stats")
            .ok_or_else(|| bad(path, "norm_stats", "missing"))?;
        let feature = |name: &str| -> Result<Option<FeatureStats>> {
            let Some(f) = ns.get(name) else {
                return Ok(None);
            };
            let Some((ka, kb)) = mode.stat_names() else {
                return Ok(None);
            };
            let vec = |k: &str| -> Result<Vec<f64>> {
                let key = format!("norm_stats.{name}.{k}");
                let arr = f
                    .get(k)
                    .and_then(Value::as_array)
                    .ok_or_else(|| bad(path, &key, "missing or not a list"))?;
                arr.iter()
                    .map(|v| {
                        v.as_f64()
                            .ok_or_else(|| bad(path, &key, "non-numeric entry"))
                    })
                    .collect()
            };
            let (a, b) = (vec(ka)?, vec(kb)?);
            if a.len() != b.len() {
                return Err(bad(
                    path,
                    &format!("norm_stats.{name}"),
                    format!("{ka} has {} values, {kb} has {}", a.len(), b.len()),
                ));
            }
            Ok(Some(FeatureStats {
                mode,
                flavor: Flavor::Openpi,
                a,
                b,
                origin: path.display().to_string(),
            }))
        };
        Ok(Self {
            state: feature("state")?,
            action: feature("actions")?,
        })
    }

    fn load_lerobot(dir: &Path) -> Result<(Self, Vec<Warning>)> {
        let mut warnings = Vec::new();
        let pre = dir.join("policy_preprocessor.json");
        let state = load_lerobot_feature(
            dir,
            &pre,
            "normalizer_processor",
            "STATE",
            "observation.state",
        )?;
        if state.is_none() {
            warnings.push(Warning(format!(
                "{}: no state stats, state passes through unnormalised",
                pre.display()
            )));
        }
        let post = dir.join("policy_postprocessor.json");
        let action = if post.is_file() {
            load_lerobot_feature(dir, &post, "unnormalizer_processor", "ACTION", "action")?
        } else {
            // Same stats are usually in the preprocessor too (it normalises training actions).
            warnings.push(Warning(format!(
                "{} missing; using action stats from {}",
                post.display(),
                pre.display()
            )));
            load_lerobot_feature(dir, &pre, "normalizer_processor", "ACTION", "action")?
        };
        if action.is_none() {
            warnings.push(Warning(format!(
                "{}: no action stats, actions are returned unnormalised",
                dir.display()
            )));
        }
        Ok((Self { state, action }, warnings))
    }

    /// Length the state must have, if stats fix it.
    pub fn state_dim(&self) -> Option<usize> {
        self.state.as_ref().map(|s| s.a.len())
    }

    /// Number of action dims the stats cover.
    pub fn action_dim(&self) -> Option<usize> {
        self.action.as_ref().map(|s| s.a.len())
    }

    /// Raw robot state -> normalised state (the π0.5 prompt bins this).
    pub fn normalize_state(&self, state: &[f32]) -> Result<Vec<f32>> {
        if let Some((index, &value)) = state.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PreprocessError::NonFiniteState { index, value });
        }
        let Some(st) = &self.state else {
            return Ok(state.to_vec());
        };
        // lerobot broadcasts stats against the state, so lengths must agree;
        // openpi slices the stats to the state's length, so shorter is fine.
        let ok = match st.flavor {
            Flavor::Lerobot { .. } => state.len() == st.a.len(),
            Flavor::Openpi => state.len() <= st.a.len(),
        };
        if !ok {
            return Err(PreprocessError::StateLength {
                expected: st.a.len(),
                got: state.len(),
                origin: format!("state stats in {}", st.origin),
            });
        }
        Ok(state
            .iter()
            .enumerate()
            .map(|(i, &x)| st.normalize(i, x))
            .collect())
    }

    /// Model output chunk (rows of `model_dim`, e.g. 32 padded dims) ->
    /// robot actions: rows cut to `action_dim`, then un-normalised.
    pub fn unnormalize_actions(
        &self,
        chunk: &[f32],
        model_dim: usize,
        action_dim: usize,
    ) -> Result<Vec<f32>> {
        if model_dim == 0 || !chunk.len().is_multiple_of(model_dim) || action_dim > model_dim {
            return Err(PreprocessError::ActionChunkShape {
                got: chunk.len(),
                model_dim,
                action_dim,
            });
        }
        if let Some(st) = &self.action {
            let stats_dim = st.a.len();
            let ok = match st.flavor {
                Flavor::Lerobot { .. } => stats_dim == action_dim,
                Flavor::Openpi => true, // extra dims pass through, as openpi does
            };
            if !ok {
                return Err(PreprocessError::ActionDim {
                    action_dim,
                    stats_dim,
                    origin: st.origin.clone(),
                });
            }
        }
        let mut out = Vec::with_capacity(chunk.len() / model_dim * action_dim);
        for row in chunk.chunks_exact(model_dim) {
            for (i, &x) in row[..action_dim].iter().enumerate() {
                out.push(match &self.action {
                    Some(st) => st.unnormalize(i, x),
                    None => x,
                });
            }
        }
        Ok(out)
    }
}

fn find_openpi_stats(dir: &Path) -> Option<PathBuf> {
    let direct = dir.join("norm_stats.json");
    if direct.is_file() {
        return Some(direct);
    }
    // openpi checkpoints keep it under assets/<asset_id>/norm_stats.json.
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir.join("assets"))
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path().join("norm_stats.json"))
        .filter(|p| p.is_file())
        .collect();
    found.sort();
    found.into_iter().next()
}

/// One feature's stats from a lerobot processor config + its safetensors.
fn load_lerobot_feature(
    dir: &Path,
    config_path: &Path,
    registry_name: &str,
    feature_type: &str,
    preferred_key: &str,
) -> Result<Option<FeatureStats>> {
    let cfg = read_json(config_path)?;
    let steps = cfg
        .get("steps")
        .and_then(Value::as_array)
        .ok_or_else(|| bad(config_path, "steps", "missing or not a list"))?;
    let Some(step) = steps
        .iter()
        .find(|s| s.get("registry_name").and_then(Value::as_str) == Some(registry_name))
    else {
        return Ok(None);
    };
    let c = step
        .get("config")
        .ok_or_else(|| bad(config_path, "config", "missing in normaliser step"))?;
    let eps = c.get("eps").and_then(Value::as_f64).unwrap_or(1e-8) as f32;
    let mode_str = c
        .get("norm_map")
        .and_then(|m| m.get(feature_type))
        .and_then(Value::as_str)
        .unwrap_or("IDENTITY");
    let mode = NormMode::parse(mode_str).ok_or_else(|| {
        bad(
            config_path,
            &format!("norm_map.{feature_type}"),
            format!("unknown mode {mode_str:?}"),
        )
    })?;
    // The feature key: the one of this type, preferring the standard name.
    let features = c.get("features").and_then(Value::as_object);
    let mut keys: Vec<&str> = features
        .map(|f| {
            f.iter()
                .filter(|(_, v)| v.get("type").and_then(Value::as_str) == Some(feature_type))
                .map(|(k, _)| k.as_str())
                .collect()
        })
        .unwrap_or_default();
    keys.sort_by_key(|k| *k != preferred_key);
    let key = keys.first().copied().unwrap_or(preferred_key);
    let Some((sa, sb)) = mode.stat_names() else {
        return Ok(None);
    };
    let Some(file) = step.get("state_file").and_then(Value::as_str) else {
        return Ok(None); // no stats saved: lerobot skips normalisation
    };
    let st_path = dir.join(file);
    let bytes = std::fs::read(&st_path).map_err(|e| bad(&st_path, "-", e.to_string()))?;
    let tensors = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| bad(&st_path, "-", e.to_string()))?;
    // lerobot would silently skip a feature whose stats are absent; a pi0.5
    // checkpoint configured for QUANTILES without them is broken, so say so.
    let read = |stat: &str| -> Result<Vec<f64>> {
        let name = format!("{key}.{stat}");
        let t = tensors.tensor(&name).map_err(|_| {
            bad(
                &st_path,
                &name,
                format!("missing; {mode_str} normalisation needs {sa} and {sb}"),
            )
        })?;
        let data = t.data();
        Ok(match t.dtype() {
            safetensors::Dtype::F32 => data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            safetensors::Dtype::F64 => data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect(),
            other => {
                return Err(bad(
                    &st_path,
                    &name,
                    format!("dtype {other:?} not supported (want F32 or F64)"),
                ))
            }
        })
    };
    let (a, b) = (read(sa)?, read(sb)?);
    if a.len() != b.len() {
        return Err(bad(
            &st_path,
            key,
            format!("{sa} has {} values, {sb} has {}", a.len(), b.len()),
        ));
    }
    Ok(Some(FeatureStats {
        mode,
        flavor: Flavor::Lerobot { eps },
        a,
        b,
        origin: st_path.display().to_string(),
    }))
}
