//! GR00T N1.5's preprocessing around its network, as lerobot 0.5.1's GR00T processors do it
//! for a LeRobot-layout checkpoint (`GrootPolicy.save_pretrained` beside
//! `make_groot_pre_post_processors(...).save_pretrained`):
//!
//! * cameras: every `VISUAL` input feature, in sorted name order (the pack step sorts the
//!   keys), each one 224² tile by torchvision's antialiased bicubic;
//! * prompt: the Eagle 2.5 chat template with one image block per camera and the task, through
//!   the Eagle processor's Qwen2 tokenizer (lerobot's cache
//!   `$HF_LEROBOT_HOME/<tokenizer_assets_repo>`, or `--tokenizer DIR`);
//! * state: min-max to [−1, 1] with the processor's stats, zero-padded; the embodiment id of
//!   the processor's tag;
//! * actions: the robot's width, un-normalised with the postprocessor's stats.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use indexmap::IndexMap;
use serde::Deserialize;
use vla_core::family::{
    camera_slot, preprocess_error, FamilyPolicy, LoadOptions, ModelInputs, Network, Observation,
    PolicySpec,
};
use vla_core::features::{camera_features, Feature};
use vla_core::{CheckpointError, PolicyError, Precision, Result};
use vla_preprocess::eagle::{eagle_pixel_values, EagleTokenizer};
use vla_preprocess::{GrootProcessor, RgbImage};

use crate::config::embodiment_id;
use crate::model::{Groot, GrootInputs, FAMILY_NAME};

/// lerobot's default Eagle processor repository (`GrootConfig.tokenizer_assets_repo`).
const DEFAULT_EAGLE_REPO: &str = "lerobot/eagle2hg-processor-groot-n1p5";

/// The fields of a LeRobot GR00T `config.json` the robot path reads.
#[derive(Deserialize)]
struct LerobotGrootConfig {
    #[serde(default)]
    input_features: IndexMap<String, Feature>,
    #[serde(default)]
    output_features: IndexMap<String, Feature>,
    embodiment_tag: Option<String>,
    tokenizer_assets_repo: Option<String>,
}

pub(crate) struct GrootPolicy {
    model: Groot,
    spec: PolicySpec,
    tokenizer: EagleTokenizer,
    processor: Option<GrootProcessor>,
    embodiment: usize,
    max_state_dim: usize,
    tokens_per_image: usize,
}

/// lerobot's `HF_LEROBOT_HOME`: `$HF_LEROBOT_HOME`, else `$HF_HOME/lerobot`, else
/// `~/.cache/huggingface/lerobot`.
fn lerobot_home() -> Option<PathBuf> {
    if let Some(home) = std::env::var_os("HF_LEROBOT_HOME") {
        return Some(PathBuf::from(home));
    }
    if let Some(hf) = std::env::var_os("HF_HOME") {
        return Some(PathBuf::from(hf).join("lerobot"));
    }
    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/huggingface/lerobot"))
}

/// The Eagle processor directory: `--tokenizer` (a directory, or a file in one), else
/// lerobot's cache of the config's `tokenizer_assets_repo`.
fn eagle_dir(given: Option<&Path>, repo: &str, checkpoint: &Path) -> Result<PathBuf> {
    let dir = match given {
        Some(path) if path.is_file() => path.parent().map(Path::to_path_buf).unwrap_or_default(),
        Some(path) => path.to_path_buf(),
        None => lerobot_home().map(|h| h.join(repo)).unwrap_or_default(),
    };
    if dir.join("tokenizer.json").is_file() || dir.join("vocab.json").is_file() {
        return Ok(dir);
    }
    Err(PolicyError::Input(format!(
        "{}: GR00T needs the Eagle processor's tokenizer (tokenizer.json, or vocab.json + merges.txt), not found in {}: pass --tokenizer DIR \
         (a copy of the `{repo}` processor directory)",
        checkpoint.display(),
        dir.display()
    )))
}

impl GrootPolicy {
    /// The tokenizer and processors first (they are small and say what is missing), then
    /// the model. Returns the load warnings beside the policy.
    pub(crate) fn load(
        dir: &Path,
        options: &LoadOptions,
        precision: Precision,
        device: &Device,
    ) -> Result<(Self, Vec<String>)> {
        let config_path = dir.join("config.json");
        let text = std::fs::read_to_string(&config_path).map_err(|source| CheckpointError::Io {
            path: config_path.clone(),
            source,
        })?;
        let json: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| CheckpointError::BadConfig {
                path: config_path.clone(),
                reason: e.to_string(),
            })?;
        if json.get("type").and_then(|t| t.as_str()) != Some("groot") {
            return Err(PolicyError::Input(format!(
                "{}: an Isaac-GR00T checkpoint: its cameras and normalisation stats live in its \
                 experiment_cfg/, which vla does not read; run raw model inputs (vla infer \
                 --inputs) or use a LeRobot GR00T checkpoint (GrootPolicy.save_pretrained with \
                 its processors)",
                dir.display()
            )));
        }
        let config: LerobotGrootConfig =
            serde_path_to_error::deserialize(&json).map_err(|e| CheckpointError::BadConfig {
                path: config_path.clone(),
                reason: format!("{}: {}", e.path(), e.inner()),
            })?;
        let repo = config
            .tokenizer_assets_repo
            .as_deref()
            .unwrap_or(DEFAULT_EAGLE_REPO);
        let eagle = eagle_dir(options.tokenizer.as_deref(), repo, dir)?;
        let tokenizer = EagleTokenizer::load_dir(&eagle).map_err(preprocess_error)?;
        let eagle_config = eagle.join("config.json");
        let eagle_config = eagle_config.is_file().then_some(eagle_config);
        let processor = GrootProcessor::load(dir).map_err(preprocess_error)?;

        let mut warnings = Vec::new();
        let tag = processor
            .as_ref()
            .map(|p| p.embodiment_tag.clone())
            .or(config.embodiment_tag.clone())
            .unwrap_or_else(|| "new_embodiment".into());
        let known = processor
            .as_ref()
            .map_or_else(|| embodiment_id(&tag), |p| p.embodiment_id);
        let embodiment = known.unwrap_or_else(|| {
            warnings.push(format!(
                "embodiment tag `{tag}` is not in the processor's mapping: embodiment 0 is used, as lerobot does"
            ));
            0
        });
        match &processor {
            None => warnings.push(format!(
                "{}: no GR00T processor (policy_preprocessor.json): state and actions are not normalised",
                dir.display()
            )),
            Some(p) if p.state.is_none() || p.action.is_none() => warnings.push(format!(
                "{}: the GR00T processors hold no min/max stats: state and actions are not normalised",
                dir.display()
            )),
            Some(_) => {}
        }

        let model = Groot::load(dir, eagle_config.as_deref(), precision, device)?;
        let head = &model.config().action_head_cfg;
        let (width, chunk_size, max_state_dim) =
            (head.action_dim, head.action_horizon, head.max_state_dim);
        let vision = &model.eagle_config().vision_config;
        let (image_size, tokens_per_image) = (vision.image_size, vision.tokens_per_image());

        let mut cameras = camera_features(&config.input_features);
        cameras.sort_by(|a, b| a.name.cmp(&b.name));
        if cameras.is_empty() {
            return Err(CheckpointError::BadConfig {
                path: config_path,
                reason: "input_features has no VISUAL camera; GR00T needs at least one".into(),
            }
            .into());
        }
        let declared_state = config
            .input_features
            .get("observation.state")
            .and_then(|f| f.shape.first().copied());
        let stats_state = processor
            .as_ref()
            .and_then(|p| p.state.as_ref())
            .map(|s| s.min.len());
        let action_dim = match &processor {
            Some(p) => p.action_dim(width),
            None => config
                .output_features
                .get("action")
                .and_then(|f| f.shape.first().copied())
                .filter(|&d| d <= width)
                .unwrap_or(width),
        };
        let spec = PolicySpec {
            family: FAMILY_NAME,
            cameras,
            image_size,
            chunk_size,
            action_width: width,
            action_dim,
            required_state_dim: stats_state.or(declared_state),
            max_state_dim: Some(max_state_dim),
            every_camera_required: true,
        };
        let policy = Self {
            model,
            spec,
            tokenizer,
            processor,
            embodiment,
            max_state_dim,
            tokens_per_image,
        };
        Ok((policy, warnings))
    }
}

impl FamilyPolicy for GrootPolicy {
    fn network(&self) -> &dyn Network {
        &self.model
    }

    fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    fn prepare(&self, observation: &Observation) -> Result<(ModelInputs, Vec<String>)> {
        let cameras = &self.spec.cameras;
        let mut frames: Vec<Option<&RgbImage>> = vec![None; cameras.len()];
        for (name, image) in &observation.images {
            let slot = camera_slot(cameras, name)?;
            if frames[slot].is_some() {
                return Err(PolicyError::Input(format!("camera `{name}` given twice")));
            }
            frames[slot] = Some(image);
        }
        let missing: Vec<&str> = cameras
            .iter()
            .zip(&frames)
            .filter(|(_, f)| f.is_none())
            .map(|(c, _)| c.short_name())
            .collect();
        if !missing.is_empty() {
            return Err(PolicyError::Input(format!(
                "GR00T needs every camera of the checkpoint; missing: {}",
                missing.join(", ")
            )));
        }
        let frames: Vec<RgbImage> = frames.into_iter().flatten().cloned().collect();
        let s = self.spec.image_size;
        let pixels = eagle_pixel_values(&frames, s);
        let pixel_values = Tensor::from_vec(pixels, (frames.len(), 3, s, s), self.model.device())?;

        let task = match &self.processor {
            Some(p) => p.task(&observation.prompt),
            None => observation.prompt.clone(),
        };
        let input_ids = self
            .tokenizer
            .encode_task(&task, frames.len(), self.tokens_per_image)
            .map_err(preprocess_error)?;

        let Some(state) = &observation.state else {
            return Err(PolicyError::Input(
                "GR00T conditions on the robot state: send it".into(),
            ));
        };
        self.spec.check_state_len(state.len())?;
        let state = match &self.processor {
            Some(p) => p.normalize_state(state).map_err(preprocess_error)?,
            None => {
                let mut padded = state.clone();
                padded.resize(self.max_state_dim, 0.0);
                padded
            }
        };
        let inputs = GrootInputs {
            input_ids,
            pixel_values,
            state,
            embodiment: self.embodiment,
        };
        Ok((ModelInputs::new(inputs), Vec::new()))
    }

    fn to_robot(&self, row: &[f32], _observation: &Observation) -> Result<Vec<f32>> {
        let width = self.spec.action_width;
        Ok(match &self.processor {
            Some(p) => p.unnormalize_actions(row, width),
            None => row
                .chunks_exact(width)
                .flat_map(|r| r[..self.spec.action_dim].iter().copied())
                .collect(),
        })
    }

    fn to_model(&self, actions: &[f32], _observation: &Observation) -> Result<Vec<f32>> {
        let width = self.spec.action_width;
        Ok(match &self.processor {
            Some(p) => p.normalize_actions(actions, width),
            None => actions.to_vec(),
        })
    }
}
