//! From what a robot has — camera frames, an instruction, its joint state — to the actions it
//! executes: the checkpoint's own preprocessing, the model, and un-normalisation, behind
//! autohorizon's [`ChunkPolicy`] so a controller can drive it with a [`ChunkRunner`].
//!
//! [`ChunkRunner`]: autohorizon::runner::ChunkRunner

use std::path::{Path, PathBuf};

use autohorizon::runner::ChunkPolicy;
use autohorizon::strategy::{ChunkRequest, PredictedChunk};
use candle_core::{Device, Tensor};
use vla_policy::noise::standard_normal;
use vla_policy::{
    AttentionCapture, Intervention, Pi05, PolicyError, Precision, PrefixInputs, Producer,
    SampleOptions, StepSelection,
};
use vla_preprocess::{
    ImagePreprocessor, Normalizer, PromptFormat, PromptTokenizer, RelativeActions, ResizeMethod,
    RgbImage,
};

use crate::chunk::{mean_of_samples, strategy_chunk};

type Result<T> = std::result::Result<T, PolicyError>;

/// Where a checkpoint (or tokenizer) directory may keep its tokenizer, in the order they are
/// looked for: HF's tokenizer.json, openpi's SentencePiece file, HF's SentencePiece file.
pub const TOKENIZER_FILES: [&str; 3] = [
    "tokenizer.json",
    "paligemma_tokenizer.model",
    "tokenizer.model",
];

/// One observation as the robot sees it.
#[derive(Debug, Clone, Default)]
pub struct Observation {
    /// Camera frames by the checkpoint's feature name (`observation.images.…`, or the
    /// short name after the last dot); cameras not given are masked off.
    pub images: Vec<(String, RgbImage)>,
    pub prompt: String,
    /// Raw (un-normalised) robot state; `None` for an empty state.
    pub state: Option<Vec<f32>>,
}

/// A predicted chunk in the robot's units, plus what produced it.
#[derive(Debug, Clone)]
pub struct RobotChunk {
    /// chunk × action_dim, un-normalised; the mean over samples when several were drawn.
    pub actions: Vec<f32>,
    pub action_dim: usize,
    /// Every sampled chunk, un-normalised (one entry unless several were requested).
    pub samples: Vec<Vec<f32>>,
    pub attention: Option<AttentionCapture>,
    /// Non-fatal notes: prompt truncated, no normalisation stats, …
    pub warnings: Vec<String>,
}

/// What loading takes besides the checkpoint directory, for what its files leave open.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// A tokenizer file to use instead of the checkpoint's own (see [`RobotPolicy::load`]).
    pub tokenizer: Option<PathBuf>,
    /// openpi's normalisation stats of this robot (`assets/<asset_id>/norm_stats.json`),
    /// for checkpoints that hold several.
    pub asset_id: Option<String>,
    /// How the prompt is written; the files cannot tell (see [`PromptFormat`]).
    pub prompt_format: PromptFormat,
}

pub struct RobotPolicy {
    model: Pi05,
    tokenizer: PromptTokenizer,
    normalizer: Normalizer,
    /// lerobot's relative actions: the state is added back to the predicted offsets.
    relative_actions: Option<RelativeActions>,
    images: ImagePreprocessor,
    action_dim: usize,
    /// Seed of the next chunk's noise; advanced per chunk so successive chunks differ.
    next_seed: u64,
    /// Attention edit applied at every expert layer and step.
    pub intervention: Option<Intervention>,
    /// Extra denoising steps to capture besides the one a strategy asks for.
    pub extra_capture: StepSelection,
    load_warnings: Vec<String>,
}

impl RobotPolicy {
    /// Loads the tokenizer (`tokenizer.json`, else openpi's `paligemma_tokenizer.model`, in the
    /// checkpoint unless given), the model and the normalisation stats saved next to it. The
    /// tokenizer is read first, so a missing one is reported before gigabytes of weights load.
    pub fn load(
        dir: &Path,
        tokenizer: Option<&Path>,
        precision: Precision,
        device: &Device,
    ) -> Result<Self> {
        let options = LoadOptions {
            tokenizer: tokenizer.map(Path::to_path_buf),
            ..LoadOptions::default()
        };
        Self::load_with(dir, &options, precision, device)
    }

    /// [`RobotPolicy::load`] with everything the checkpoint's files leave open.
    ///
    /// Frames are resized as the checkpoint's producer does ([`Producer`]): lerobot inside
    /// its model, openpi in its client.
    pub fn load_with(
        dir: &Path,
        options: &LoadOptions,
        precision: Precision,
        device: &Device,
    ) -> Result<Self> {
        let tokenizer_path: PathBuf = match &options.tokenizer {
            Some(path) => path.clone(),
            None => TOKENIZER_FILES
                .iter()
                .map(|name| dir.join(name))
                .find(|path| path.is_file())
                .ok_or_else(|| {
                    // Published π0.5 checkpoints do not ship PaliGemma's tokenizer; say where it is.
                    PolicyError::Input(format!(
                        "{} has no tokenizer.json: pass --tokenizer PATH (PaliGemma's tokenizer.json, from google/paligemma-3b-pt-224, or openpi's paligemma_tokenizer.model)",
                        dir.display()
                    ))
                })?,
        };
        let config = vla_policy::ModelConfig::from_file(&dir.join("config.json"))?;
        let tokenizer = PromptTokenizer::from_file(&tokenizer_path, config.tokenizer_max_length)
            .map_err(preprocess_error)?
            .with_format(options.prompt_format, config.max_state_dim);
        let relative_actions =
            RelativeActions::load(dir, config.relative_actions).map_err(preprocess_error)?;
        let (normalizer, warnings) = Normalizer::load_for_asset(dir, options.asset_id.as_deref())
            .map_err(preprocess_error)?;
        let model = Pi05::load(dir, precision, device)?;
        let cfg = model.config();
        let resize = match cfg.producer {
            Producer::Lerobot => ResizeMethod::LerobotTorch,
            Producer::Openpi => ResizeMethod::OpenpiClient,
        };
        let action_dim = cfg
            .action_dim
            .or(normalizer.action_dim())
            .unwrap_or(cfg.max_action_dim)
            .min(cfg.max_action_dim);
        Ok(Self {
            images: ImagePreprocessor::with_method(cfg.vision.image_size, resize),
            tokenizer,
            normalizer,
            relative_actions,
            action_dim,
            next_seed: 0,
            intervention: None,
            extra_capture: StepSelection::None,
            load_warnings: warnings.into_iter().map(|w| w.0).collect(),
            model,
        })
    }

    pub fn model(&self) -> &Pi05 {
        &self.model
    }

    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The state length this checkpoint requires: fixed by its normalisation stats, else by
    /// config.json's state feature — unless that is `max_state_dim`, which lerobot declares for
    /// checkpoints saved without a state feature (pi05_base) and which only bounds the length.
    pub fn required_state_dim(&self) -> Option<usize> {
        let cfg = self.model.config();
        self.normalizer
            .state_dim()
            .or(cfg.state_dim.filter(|&n| n != cfg.max_state_dim))
    }

    /// Warnings raised while loading (e.g. no normalisation stats: identity is used).
    pub fn load_warnings(&self) -> &[String] {
        &self.load_warnings
    }

    /// Seeds the noise of the next chunk (each chunk then advances the seed by one).
    pub fn set_seed(&mut self, seed: u64) {
        self.next_seed = seed;
    }

    /// The checkpoint's camera names, in slot order.
    pub fn camera_names(&self) -> Vec<String> {
        self.model
            .config()
            .cameras
            .iter()
            .map(|c| c.name.clone())
            .collect()
    }

    fn camera_slot(&self, name: &str) -> Result<usize> {
        let cameras = &self.model.config().cameras;
        cameras
            .iter()
            .position(|c| c.is_called(name))
            .ok_or_else(|| {
                let known: Vec<&str> = cameras.iter().map(|c| c.short_name()).collect();
                PolicyError::Input(format!(
                    "unknown camera `{name}` (this checkpoint has: {})",
                    known.join(", ")
                ))
            })
    }

    /// Preprocesses an observation into the model's raw inputs.
    pub fn prepare(&self, observation: &Observation) -> Result<(PrefixInputs, Vec<String>)> {
        let cfg = self.model.config();
        let slots = cfg.cameras.len().max(1);
        let mut frames: Vec<Option<&RgbImage>> = vec![None; slots];
        for (name, image) in &observation.images {
            let slot = if cfg.cameras.is_empty() {
                0
            } else {
                self.camera_slot(name)?
            };
            if frames[slot].is_some() {
                return Err(PolicyError::Input(format!("camera `{name}` given twice")));
            }
            frames[slot] = Some(image);
        }
        let device = self.model.device();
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
        let state = observation.state.clone().unwrap_or_default();
        if observation.state.is_some() {
            match (self.required_state_dim(), cfg.state_dim) {
                (Some(expected), _) if state.len() != expected => {
                    return Err(PolicyError::Input(format!(
                        "state has {} values, this checkpoint expects {expected}",
                        state.len()
                    )))
                }
                (None, Some(most)) if state.len() > most => {
                    return Err(PolicyError::Input(format!(
                        "state has {} values, this checkpoint takes at most {most}",
                        state.len()
                    )))
                }
                _ => {}
            }
        }
        if self.relative_actions.is_some() && state.len() < self.action_dim {
            return Err(PolicyError::Input(format!(
                "this checkpoint predicts actions relative to the robot state: send the state ({} values or more, got {})",
                self.action_dim,
                state.len()
            )));
        }
        let normalized = self
            .normalizer
            .normalize_state(&state)
            .map_err(preprocess_error)?;
        let tokenized = self
            .tokenizer
            .encode(&observation.prompt, &normalized)
            .map_err(preprocess_error)?;
        let warnings = tokenized
            .warning(self.tokenizer.max_len())
            .into_iter()
            .map(|w| w.0)
            .collect();
        Ok((
            PrefixInputs {
                images,
                image_masks,
                tokens: tokenized.tokens,
                token_mask: tokenized.mask,
            },
            warnings,
        ))
    }

    /// Predicts one chunk; `noise` (B, chunk, max_action_dim) overrides the seeded draw.
    pub fn predict_chunk(
        &mut self,
        observation: &Observation,
        request: &ChunkRequest,
        noise: Option<Tensor>,
    ) -> Result<RobotChunk> {
        let (inputs, warnings) = self.prepare(observation)?;
        let cfg = self.model.config();
        let samples = request.samples.max(1);
        let noise = match noise {
            Some(noise) => noise,
            None => {
                let seed = self.next_seed;
                self.next_seed = self.next_seed.wrapping_add(1);
                standard_normal(
                    seed,
                    (samples, cfg.chunk_size, cfg.max_action_dim),
                    self.model.device(),
                )?
            }
        };
        let mut capture = self.extra_capture.clone();
        if let Some(step) = request.capture_step {
            capture = capture.with(step);
        }
        let options = SampleOptions {
            num_steps: None,
            capture,
            intervention: self.intervention,
        };
        let sample = self.model.sample_actions(&inputs, &noise, &options)?;

        let (batch, chunk, model_dim) = sample.actions.dims3()?;
        let raw = sample.actions.flatten_all()?.to_vec1::<f32>()?;
        let mut unnormalized = Vec::with_capacity(batch);
        for row in raw.chunks_exact(chunk * model_dim) {
            let mut actions = self
                .normalizer
                .unnormalize_actions(row, model_dim, self.action_dim)
                .map_err(preprocess_error)?;
            if let Some(relative) = &self.relative_actions {
                let state = observation.state.as_deref().unwrap_or_default();
                relative
                    .to_absolute(&mut actions, self.action_dim, state)
                    .map_err(preprocess_error)?;
            }
            unnormalized.push(actions);
        }
        Ok(RobotChunk {
            actions: mean_of_samples(&unnormalized),
            action_dim: self.action_dim,
            samples: unnormalized,
            attention: sample.attention,
            warnings,
        })
    }
}

impl ChunkPolicy for RobotPolicy {
    type Observation = Observation;
    type Error = PolicyError;

    fn predict(
        &mut self,
        observation: &Observation,
        request: &ChunkRequest,
    ) -> Result<PredictedChunk> {
        let chunk = self.predict_chunk(observation, request, None)?;
        strategy_chunk(
            chunk.samples,
            chunk.action_dim,
            chunk.attention.as_ref(),
            request,
        )
    }
}

fn preprocess_error(e: vla_preprocess::PreprocessError) -> PolicyError {
    PolicyError::Input(e.to_string())
}
