//! lerobot ≥ 0.5.1's relative actions (`use_relative_actions: true`): the model predicts
//! `action - state` on some joints, and the postprocessor adds the state back after
//! un-normalising (`AbsoluteActionsProcessorStep`, reading the raw state its paired
//! `RelativeActionsProcessorStep` cached). Which joints: the preprocessor step's
//! `exclude_joints` matched against its `action_names`, as `_build_mask` does.

use std::path::Path;

use serde::Deserialize;

use super::lerobot::ProcessorFile;
use super::stats::{bad, read_json};
use crate::error::{PreprocessError, Result};

const RELATIVE_STEP: &str = "relative_actions_processor";
const ABSOLUTE_STEP: &str = "absolute_actions_processor";

#[derive(Deserialize)]
struct RelativeConfig {
    #[serde(default)]
    enabled: bool,
    #[serde(default)]
    exclude_joints: Vec<String>,
    action_names: Option<Vec<String>>,
}

#[derive(Deserialize)]
struct AbsoluteConfig {
    #[serde(default)]
    enabled: bool,
}

/// The joints whose predicted actions are offsets from the state.
#[derive(Debug, Clone, PartialEq)]
pub struct RelativeActions {
    exclude_joints: Vec<String>,
    action_names: Option<Vec<String>>,
}

fn step_config<T: serde::de::DeserializeOwned>(path: &Path, name: &str) -> Result<Option<T>> {
    if !path.is_file() {
        return Ok(None);
    }
    let file: ProcessorFile = read_json(path)?;
    let Some((index, step)) = file.step(name) else {
        return Ok(None);
    };
    let config = step.config.clone().unwrap_or_default();
    serde_path_to_error::deserialize(config)
        .map(Some)
        .map_err(|e| {
            let key = format!("steps[{index}].config.{}", e.path());
            bad(path, &key, e.into_inner().to_string())
        })
}

impl RelativeActions {
    /// What the checkpoint's processor files say: `None` when the postprocessor does not
    /// convert back to absolute actions. `config_says` is config.json's
    /// `use_relative_actions`, checked against the files so neither is silently ignored.
    pub fn load(dir: &Path, config_says: bool) -> Result<Option<Self>> {
        let (pre, post) = (
            dir.join("policy_preprocessor.json"),
            dir.join("policy_postprocessor.json"),
        );
        let absolute =
            step_config::<AbsoluteConfig>(&post, ABSOLUTE_STEP)?.is_some_and(|c| c.enabled);
        if !absolute {
            if config_says {
                return Err(bad(
                    &post,
                    ABSOLUTE_STEP,
                    "config.json sets use_relative_actions but this file has no enabled absolute_actions_processor step, \
                     so the joints to convert are unknown; save the policy's processors with lerobot >= 0.5.1",
                ));
            }
            return Ok(None);
        }
        let relative = step_config::<RelativeConfig>(&pre, RELATIVE_STEP)?.ok_or_else(|| {
            bad(
                &pre,
                RELATIVE_STEP,
                "missing: the postprocessor converts relative actions back but no relative_actions_processor step says on which joints",
            )
        })?;
        Ok(Some(Self {
            exclude_joints: if relative.enabled {
                relative.exclude_joints
            } else {
                Vec::new()
            },
            action_names: relative.action_names,
        }))
    }

    /// lerobot's `_build_mask`: a joint is relative unless its lower-cased name contains an
    /// excluded token; without names every joint is.
    pub fn mask(&self, action_dim: usize) -> Vec<bool> {
        let tokens: Vec<String> = self
            .exclude_joints
            .iter()
            .filter(|t| !t.is_empty())
            .map(|t| t.to_lowercase())
            .collect();
        let Some(names) = self.action_names.as_ref().filter(|_| !tokens.is_empty()) else {
            return vec![true; action_dim];
        };
        let mut mask: Vec<bool> = names
            .iter()
            .take(action_dim)
            .map(|name| {
                let name = name.to_lowercase();
                !tokens.iter().any(|t| name.contains(t.as_str()))
            })
            .collect();
        mask.resize(action_dim, true);
        mask
    }

    /// `to_absolute_actions`: adds the raw `state` to every step of a chunk×`action_dim`
    /// chunk on the masked joints.
    pub fn to_absolute(&self, actions: &mut [f32], action_dim: usize, state: &[f32]) -> Result<()> {
        self.shift(actions, action_dim, state, 1.0)
    }

    /// The inverse of [`RelativeActions::to_absolute`]: subtracts the raw `state` on the masked
    /// joints, as lerobot's RTC runtime re-anchors a remainder on the new observation's state
    /// (`reanchor_relative_rtc_prefix`).
    pub fn to_relative(&self, actions: &mut [f32], action_dim: usize, state: &[f32]) -> Result<()> {
        self.shift(actions, action_dim, state, -1.0)
    }

    /// Adds `sign`·state to every step on the masked joints.
    fn shift(
        &self,
        actions: &mut [f32],
        action_dim: usize,
        state: &[f32],
        sign: f32,
    ) -> Result<()> {
        if state.len() < action_dim {
            return Err(PreprocessError::StateLength {
                got: state.len(),
                expected: action_dim,
                origin: "the checkpoint predicts actions relative to the state: one state value per action".into(),
            });
        }
        let mask = self.mask(action_dim);
        for step in actions.chunks_exact_mut(action_dim) {
            for ((a, s), relative) in step.iter_mut().zip(state).zip(&mask) {
                if *relative {
                    *a += sign * s;
                }
            }
        }
        Ok(())
    }
}
