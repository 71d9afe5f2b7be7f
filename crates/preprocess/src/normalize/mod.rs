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
//!
//! Each source's files are read as serde types in its own module ([`lerobot`], [`openpi`]);
//! errors name the file and the path of the offending entry inside it.

use std::path::Path;

use crate::error::{PreprocessError, Result, Warning};

mod groot;
mod lerobot;
mod openpi;
mod relative;
mod stats;

pub use groot::{GrootProcessor, MinMax};
pub use relative::RelativeActions;
pub use stats::NormMode;
use stats::{FeatureStats, Flavor};

/// Checkpoint normalisation for the state input and the action output.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalizer {
    state: Option<FeatureStats>,
    action: Option<FeatureStats>,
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
        Self::load_for_asset(checkpoint_dir, None)
    }

    /// [`Normalizer::load`], picking openpi's `assets/<asset_id>/norm_stats.json` where the
    /// checkpoint holds stats for several robots (a base checkpoint holds nine).
    pub fn load_for_asset(
        checkpoint_dir: impl AsRef<Path>,
        asset_id: Option<&str>,
    ) -> Result<(Self, Vec<Warning>)> {
        let dir = checkpoint_dir.as_ref();
        let pre = dir.join("policy_preprocessor.json");
        if pre.is_file() && asset_id.is_none() {
            return Self::load_lerobot(dir);
        }
        if let Some(p) = openpi::find_stats(dir, asset_id)? {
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
        let (state, action) = openpi::load(path.as_ref(), mode)?;
        Ok(Self { state, action })
    }

    fn load_lerobot(dir: &Path) -> Result<(Self, Vec<Warning>)> {
        let mut warnings = Vec::new();
        let pre = dir.join("policy_preprocessor.json");
        let state = lerobot::load_feature(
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
            lerobot::load_feature(dir, &post, "unnormalizer_processor", "ACTION", "action")?
        } else {
            // Same stats are usually in the preprocessor too (it normalises training actions).
            warnings.push(Warning(format!(
                "{} missing; using action stats from {}",
                post.display(),
                pre.display()
            )));
            lerobot::load_feature(dir, &pre, "normalizer_processor", "ACTION", "action")?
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

    /// Robot actions (rows of `action_dim`) → the model's normalised space: the inverse of
    /// [`Normalizer::unnormalize_actions`], as lerobot's preprocessor normalises actions (and
    /// its RTC runtime a remainder given in the robot's units). openpi dims past the stats pass
    /// through as they came out.
    pub fn normalize_actions(&self, actions: &[f32], action_dim: usize) -> Result<Vec<f32>> {
        if action_dim == 0 || !actions.len().is_multiple_of(action_dim) {
            return Err(PreprocessError::ActionChunkShape {
                got: actions.len(),
                model_dim: action_dim,
                action_dim,
            });
        }
        let Some(st) = &self.action else {
            return Ok(actions.to_vec());
        };
        if matches!(st.flavor, Flavor::Lerobot { .. }) && st.a.len() != action_dim {
            return Err(PreprocessError::ActionDim {
                action_dim,
                stats_dim: st.a.len(),
                origin: st.origin.clone(),
            });
        }
        Ok(actions
            .chunks_exact(action_dim)
            .flat_map(|row| {
                row.iter().enumerate().map(|(i, &x)| match i < st.a.len() {
                    true => st.normalize(i, x),
                    false => match st.mode {
                        NormMode::MeanStd => (x as f64 / (1.0 + 1e-6)) as f32,
                        _ => x,
                    },
                })
            })
            .collect())
    }
}
