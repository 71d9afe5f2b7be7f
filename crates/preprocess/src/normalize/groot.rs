//! GR00T N1.5's processor files as lerobot 0.5.1 saves them (`make_groot_pre_post_processors`
//! then `save_pretrained`): `policy_preprocessor.json`'s `groot_pack_inputs_v3` step (its
//! config: padding sizes, embodiment tag and mapping, language handling; its state file:
//! `observation.state.min/max`, `action.min/max`) and `policy_postprocessor.json`'s
//! `groot_action_unpack_unnormalize_v1` step (the robot's action width; the same stats).
//! Math as those steps compute it, in float32.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use super::lerobot::{ProcessorFile, StateFile};
use super::stats::{bad, read_json};
use crate::eagle::groot_min_max;
use crate::error::{PreprocessError, Result};

const PACK_STEP: &str = "groot_pack_inputs_v3";
const UNPACK_STEP: &str = "groot_action_unpack_unnormalize_v1";

/// Per-dimension bounds of one feature.
#[derive(Debug, Clone, PartialEq)]
pub struct MinMax {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

#[derive(Deserialize)]
struct PackConfig {
    max_state_dim: usize,
    max_action_dim: usize,
    #[serde(default = "default_language_key")]
    language_key: String,
    #[serde(default)]
    formalize_language: bool,
    embodiment_tag: String,
    embodiment_mapping: BTreeMap<String, usize>,
    #[serde(default = "yes")]
    normalize_min_max: bool,
}

fn default_language_key() -> String {
    "task".into()
}

fn yes() -> bool {
    true
}

#[derive(Deserialize)]
struct UnpackConfig {
    #[serde(default)]
    env_action_dim: usize,
    #[serde(default = "yes")]
    normalize_min_max: bool,
}

/// What lerobot's GR00T processors do around the model, read from a checkpoint directory.
#[derive(Debug, Clone, PartialEq)]
pub struct GrootProcessor {
    pub max_state_dim: usize,
    pub max_action_dim: usize,
    /// The embodiment the policy was trained for and its id in the step's mapping (`None`:
    /// the tag is not in it, where lerobot silently uses 0).
    pub embodiment_tag: String,
    pub embodiment_id: Option<usize>,
    /// Lower-case the task and keep letters, digits and spaces (`formalize_language`).
    pub formalize_language: bool,
    pub state: Option<MinMax>,
    pub action: Option<MinMax>,
    /// The robot's action width; 0 keeps the model's.
    pub env_action_dim: usize,
}

impl GrootProcessor {
    /// The processors saved in `dir`; `None` when it has no `policy_preprocessor.json` with a
    /// `groot_pack_inputs_v3` step.
    pub fn load(dir: &Path) -> Result<Option<Self>> {
        let pre_path = dir.join("policy_preprocessor.json");
        if !pre_path.is_file() {
            return Ok(None);
        }
        let pre: ProcessorFile = read_json(&pre_path)?;
        let Some((index, step)) = pre.step(PACK_STEP) else {
            return Ok(None);
        };
        let pack: PackConfig = step_config(&pre_path, index, step.config.as_ref())?;
        if pack.language_key != "task" {
            return Err(bad(
                &pre_path,
                &format!("steps[{index}].config.language_key"),
                format!(
                    "`{}`: only the task instruction (`task`) is supported",
                    pack.language_key.escape_debug()
                ),
            ));
        }
        let pack_stats = StateFile::open(dir, &pre_path, index, step)?;
        let state = match (&pack_stats, pack.normalize_min_max) {
            (Some(stats), true) => min_max(stats, "observation.state")?,
            _ => None,
        };

        let post_path = dir.join("policy_postprocessor.json");
        let (unpack, action) = if post_path.is_file() {
            let post: ProcessorFile = read_json(&post_path)?;
            match post.step(UNPACK_STEP) {
                Some((index, step)) => {
                    let unpack: UnpackConfig =
                        step_config(&post_path, index, step.config.as_ref())?;
                    let stats = StateFile::open(dir, &post_path, index, step)?;
                    let action = match (&stats, unpack.normalize_min_max) {
                        (Some(stats), true) => min_max(stats, "action")?,
                        _ => None,
                    };
                    (Some(unpack), action)
                }
                None => (None, None),
            }
        } else {
            (None, None)
        };
        let embodiment_id = pack.embodiment_mapping.get(&pack.embodiment_tag).copied();
        Ok(Some(Self {
            max_state_dim: pack.max_state_dim,
            max_action_dim: pack.max_action_dim,
            embodiment_id,
            embodiment_tag: pack.embodiment_tag,
            formalize_language: pack.formalize_language,
            state,
            action,
            env_action_dim: unpack.map_or(0, |u| u.env_action_dim),
        }))
    }

    /// The task as the pack step hands it on: lerobot's default for an empty one, and the
    /// formalised text where the checkpoint asks for it.
    pub fn task(&self, task: &str) -> String {
        let task = if task.is_empty() {
            "Perform the task."
        } else {
            task
        };
        if !self.formalize_language {
            return task.to_string();
        }
        task.to_lowercase()
            .chars()
            .filter(|c| c.is_alphanumeric() || c.is_whitespace())
            .collect()
    }

    /// The state the model takes: min-max normalised to [−1, 1] (where stats were saved),
    /// zero-padded to `max_state_dim`. lerobot pads short stats and truncates long states
    /// silently; a length that does not match the stats is refused here instead.
    pub fn normalize_state(&self, state: &[f32]) -> Result<Vec<f32>> {
        match &self.state {
            Some(stats) => groot_min_max(state, &stats.min, &stats.max, self.max_state_dim),
            None => {
                if state.len() > self.max_state_dim {
                    return Err(PreprocessError::StateLength {
                        expected: self.max_state_dim,
                        got: state.len(),
                        origin: "the processor's max_state_dim".into(),
                    });
                }
                let mut padded = state.to_vec();
                padded.resize(self.max_state_dim, 0.0);
                Ok(padded)
            }
        }
    }

    /// The robot's width of the model's `width`-wide action rows.
    pub fn action_dim(&self, width: usize) -> usize {
        match (self.env_action_dim, &self.action) {
            (d, _) if d > 0 && d <= width => d,
            (_, Some(stats)) if stats.min.len() <= width => stats.min.len(),
            _ => width,
        }
    }

    /// Rows of `width` model actions → the robot's `action_dim(width)` in its units, as
    /// `GrootActionUnpackUnnormalizeStep` computes each row: `(a + 1)·0.5·(max − min) + min`,
    /// and `min` where max = min; stats shorter than the row are zero-padded, as lerobot does.
    pub fn unnormalize_actions(&self, actions: &[f32], width: usize) -> Vec<f32> {
        let d = self.action_dim(width);
        let mut out = Vec::with_capacity(actions.len() / width.max(1) * d);
        for row in actions.chunks_exact(width.max(1)) {
            for (i, &a) in row[..d].iter().enumerate() {
                out.push(match &self.action {
                    None => a,
                    Some(stats) => {
                        let lo = stats.min.get(i).copied().unwrap_or(0.0);
                        let hi = stats.max.get(i).copied().unwrap_or(0.0);
                        let denom = hi - lo;
                        if denom == 0.0 {
                            lo
                        } else {
                            (a + 1.0) * 0.5 * denom + lo
                        }
                    }
                });
            }
        }
        out
    }

    /// Robot actions (rows of `action_dim(width)`) → the model's [−1, 1] space: the inverse of
    /// [`GrootProcessor::unnormalize_actions`], 2·(x − min)/(max − min) − 1, and 0 where
    /// max = min (every model value un-normalises to `min` there).
    pub fn normalize_actions(&self, actions: &[f32], width: usize) -> Vec<f32> {
        let d = self.action_dim(width).max(1);
        actions
            .chunks_exact(d)
            .flat_map(|row| {
                row.iter().enumerate().map(|(i, &x)| match &self.action {
                    None => x,
                    Some(stats) => {
                        let lo = stats.min.get(i).copied().unwrap_or(0.0);
                        let hi = stats.max.get(i).copied().unwrap_or(0.0);
                        let denom = hi - lo;
                        if denom == 0.0 {
                            0.0
                        } else {
                            2.0 * (x - lo) / denom - 1.0
                        }
                    }
                })
            })
            .collect()
    }
}

fn step_config<T: serde::de::DeserializeOwned>(
    path: &Path,
    index: usize,
    config: Option<&serde_json::Value>,
) -> Result<T> {
    let config = config.ok_or_else(|| bad(path, &format!("steps[{index}].config"), "missing"))?;
    serde_path_to_error::deserialize(config).map_err(|e| {
        let key = format!("steps[{index}].config.{}", e.path());
        bad(path, &key, e.into_inner().to_string())
    })
}

/// `key.min` / `key.max` of a state file, `None` when neither is there (lerobot then leaves
/// the feature as it is); one without the other is refused.
fn min_max(stats: &StateFile, key: &str) -> Result<Option<MinMax>> {
    let f32s = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
    let min = stats.values(&format!("{key}.min"))?;
    let max = stats.values(&format!("{key}.max"))?;
    match (min, max) {
        (None, None) => Ok(None),
        (Some(min), Some(max)) if min.len() == max.len() => Ok(Some(MinMax {
            min: f32s(min),
            max: f32s(max),
        })),
        (Some(min), Some(max)) => Err(bad(
            &stats.path,
            key,
            format!("min has {} values, max has {}", min.len(), max.len()),
        )),
        _ => Err(bad(
            &stats.path,
            key,
            "has only one of min and max; min-max normalisation needs both",
        )),
    }
}
