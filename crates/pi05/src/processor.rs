//! π0.5's preprocessing around its network, as the checkpoint's producer does it: frames
//! resized (lerobot inside its model, openpi in its client) into the camera slots (a camera not
//! given is masked), the state normalised and written into the prompt, actions un-normalised
//! (and made absolute where lerobot trained on relative actions). All but the prompt is
//! [`Pipeline`], which π0 shares.

use std::path::{Path, PathBuf};

use candle_core::Tensor;
use vla_core::family::{camera_slot, preprocess_error, LoadOptions, Observation, PolicySpec};
use vla_core::{PolicyError, Result};
use vla_preprocess::{
    ImagePreprocessor, Normalizer, PromptTokenizer, RelativeActions, ResizeMethod, RgbImage,
    Tokenized,
};

use crate::config::{ModelConfig, Producer};
use crate::prefix::PrefixInputs;

/// Where a checkpoint (or tokenizer) directory may keep its tokenizer, in the order they are
/// looked for: HF's tokenizer.json, openpi's SentencePiece file, HF's SentencePiece file.
pub const TOKENIZER_FILES: [&str; 3] = [
    "tokenizer.json",
    "paligemma_tokenizer.model",
    "tokenizer.model",
];

/// The preprocessing π0 and π0.5 share (lerobot's processors for both are
/// `make_default_policy_processor_steps` around a tokenizer step): the cameras into their slots,
/// the state normalised, the actions un-normalised and made absolute.
pub struct Pipeline {
    cfg: ModelConfig,
    spec: PolicySpec,
    tokenizer: PromptTokenizer,
    normalizer: Normalizer,
    /// lerobot's relative actions: the state is added back to the predicted offsets.
    relative_actions: Option<RelativeActions>,
    images: ImagePreprocessor,
}

impl Pipeline {
    /// The tokenizer first (so a missing one is reported before gigabytes of weights load),
    /// then the stats, for the checkpoint in `dir` whose config is `cfg`. Returns the load
    /// warnings beside the pipeline.
    pub fn load(
        dir: &Path,
        options: &LoadOptions,
        cfg: &ModelConfig,
        family: &'static str,
    ) -> Result<(Self, Vec<String>)> {
        let tokenizer_path: PathBuf = match &options.tokenizer {
            Some(path) => path.clone(),
            None => TOKENIZER_FILES
                .iter()
                .map(|name| dir.join(name))
                .find(|path| path.is_file())
                .ok_or_else(|| {
                    // Published π checkpoints do not ship PaliGemma's tokenizer; say where it is.
                    PolicyError::Input(format!(
                        "{} has no tokenizer.json: pass --tokenizer PATH (PaliGemma's tokenizer.json, from google/paligemma-3b-pt-224, or openpi's paligemma_tokenizer.model)",
                        dir.display()
                    ))
                })?,
        };
        let tokenizer = PromptTokenizer::from_file(&tokenizer_path, cfg.tokenizer_max_length)
            .map_err(preprocess_error)?
            .with_format(options.prompt_format, cfg.max_state_dim);
        let relative_actions =
            RelativeActions::load(dir, cfg.relative_actions).map_err(preprocess_error)?;
        let (normalizer, warnings) = Normalizer::load_for_asset(dir, options.asset_id.as_deref())
            .map_err(preprocess_error)?;
        let resize = match cfg.producer {
            Producer::Lerobot => ResizeMethod::LerobotTorch,
            Producer::Openpi => ResizeMethod::OpenpiClient,
        };
        let action_dim = cfg
            .action_dim
            .or(normalizer.action_dim())
            .unwrap_or(cfg.max_action_dim)
            .min(cfg.max_action_dim);
        let spec = PolicySpec {
            family,
            cameras: cfg.cameras.clone(),
            image_size: cfg.vision.image_size,
            chunk_size: cfg.chunk_size,
            action_width: cfg.max_action_dim,
            action_dim,
            // Fixed by the stats, else by config.json's state feature — unless that is
            // `max_state_dim`, which lerobot declares for checkpoints saved without a state
            // feature (pi05_base) and which only bounds the length.
            required_state_dim: normalizer
                .state_dim()
                .or(cfg.state_dim.filter(|&n| n != cfg.max_state_dim)),
            max_state_dim: cfg.state_dim,
            every_camera_required: false,
        };
        let pipeline = Self {
            images: ImagePreprocessor::with_method(cfg.vision.image_size, resize),
            tokenizer,
            normalizer,
            relative_actions,
            spec,
            cfg: cfg.clone(),
        };
        Ok((pipeline, warnings.into_iter().map(|w| w.0).collect()))
    }

    pub fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    pub fn tokenizer(&self) -> &PromptTokenizer {
        &self.tokenizer
    }

    /// The frames in their camera slots, resized; a camera not given is a masked slot.
    fn images(
        &self,
        observation: &Observation,
        device: &candle_core::Device,
    ) -> Result<(Vec<Tensor>, Vec<bool>)> {
        let cfg = &self.cfg;
        let slots = cfg.cameras.len().max(1);
        let mut frames: Vec<Option<&RgbImage>> = vec![None; slots];
        for (name, image) in &observation.images {
            let slot = if cfg.cameras.is_empty() {
                0
            } else {
                camera_slot(&cfg.cameras, name)?
            };
            if frames[slot].is_some() {
                return Err(PolicyError::Input(format!("camera `{name}` given twice")));
            }
            frames[slot] = Some(image);
        }
        let s = cfg.vision.image_size;
        let mut images = Vec::with_capacity(slots);
        let mut image_masks = Vec::with_capacity(slots);
        for frame in frames {
            let processed = self
                .images
                .process_optional(frame)
                .map_err(preprocess_error)?;
            images.push(Tensor::from_vec(processed.pixels, (3, s, s), device)?);
            image_masks.push(processed.mask);
        }
        Ok((images, image_masks))
    }

    /// The prefix inputs: the frames in their slots and the tokenized prompt, with the
    /// tokenizer's warnings (the prompt cut off).
    pub fn prefix(
        &self,
        observation: &Observation,
        device: &candle_core::Device,
        tokenized: Tokenized,
    ) -> Result<(PrefixInputs, Vec<String>)> {
        let (images, image_masks) = self.images(observation, device)?;
        let warnings = tokenized
            .warning(self.tokenizer.max_len())
            .into_iter()
            .map(|w| w.0)
            .collect();
        let inputs = PrefixInputs {
            images,
            image_masks,
            tokens: tokenized.tokens,
            token_mask: tokenized.mask,
        };
        Ok((inputs, warnings))
    }

    /// The observation's state, checked against the checkpoint and normalised.
    pub fn normalized_state(&self, observation: &Observation) -> Result<Vec<f32>> {
        let state = observation.state.clone().unwrap_or_default();
        if observation.state.is_some() {
            self.spec.check_state_len(state.len())?;
        }
        if self.relative_actions.is_some() && state.len() < self.spec.action_dim {
            return Err(PolicyError::Input(format!(
                "this checkpoint predicts actions relative to the robot state: send the state ({} values or more, got {})",
                self.spec.action_dim,
                state.len()
            )));
        }
        self.normalizer
            .normalize_state(&state)
            .map_err(preprocess_error)
    }

    /// See [`FamilyPolicy::to_robot`].
    pub fn to_robot(&self, row: &[f32], observation: &Observation) -> Result<Vec<f32>> {
        let (width, action_dim) = (self.spec.action_width, self.spec.action_dim);
        let mut actions = self
            .normalizer
            .unnormalize_actions(row, width, action_dim)
            .map_err(preprocess_error)?;
        if let Some(relative) = &self.relative_actions {
            let state = observation.state.as_deref().unwrap_or_default();
            relative
                .to_absolute(&mut actions, action_dim, state)
                .map_err(preprocess_error)?;
        }
        Ok(actions)
    }

    /// See [`FamilyPolicy::to_model`].
    pub fn to_model(&self, actions: &[f32], observation: &Observation) -> Result<Vec<f32>> {
        let action_dim = self.spec.action_dim;
        let mut actions = actions.to_vec();
        if let Some(relative) = &self.relative_actions {
            let state = observation.state.as_deref().unwrap_or_default();
            relative
                .to_relative(&mut actions, action_dim, state)
                .map_err(preprocess_error)?;
        }
        self.normalizer
            .normalize_actions(&actions, action_dim)
            .map_err(preprocess_error)
    }
}
