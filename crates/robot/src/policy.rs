//! From what a robot has — camera frames, an instruction, its joint state — to the actions it
//! executes, for every model family: the family's own preprocessing and normalisation
//! ([`FamilyPolicy`], in each family's crate) around its network, and — written once here —
//! the noise seeds, the capture a strategy asks for, the samples and their mean, behind
//! autohorizon's [`ChunkPolicy`] so a controller can drive it with a [`ChunkRunner`].
//!
//! [`ChunkRunner`]: autohorizon::runner::ChunkRunner

use std::path::Path;

use autohorizon::runner::ChunkPolicy;
use autohorizon::strategy::{ChunkRequest, PredictedChunk};
use autohorizon::{RealtimePolicy, Remainder};
use candle_core::{Device, Tensor};
use vla_core::noise::standard_normal;
use vla_core::{
    AttentionCapture, Intervention, PolicyError, Precision, RtcGuide, RtcSettings, SampleOptions,
    StepSelection,
};

use crate::chunk::{mean_of_samples, sample_chunks, strategy_chunk};
use crate::family::family_of;
use vla_core::family::{FamilyPolicy, LoadOptions, ModelInputs, Network, Observation, PolicySpec};

type Result<T> = std::result::Result<T, PolicyError>;

/// A predicted chunk in the robot's units, plus what produced it.
#[derive(Debug, Clone)]
pub struct RobotChunk {
    /// chunk × action_dim, un-normalised; the mean over samples when several were drawn.
    pub actions: Vec<f32>,
    pub action_dim: usize,
    /// Every sampled chunk, un-normalised (one entry unless several were requested).
    pub samples: Vec<Vec<f32>>,
    pub attention: Option<AttentionCapture>,
    /// Further captured attention under its own name (GR00T's cross-attention; see
    /// [`ModelSample::extra_attention`](crate::ModelSample)).
    pub extra_attention: Vec<(String, Vec<usize>, Vec<f32>)>,
    /// Non-fatal notes: prompt truncated, no normalisation stats, …
    pub warnings: Vec<String>,
}

pub struct RobotPolicy {
    family: Box<dyn FamilyPolicy>,
    /// Seed of the next chunk's noise; advanced per chunk so successive chunks differ.
    next_seed: u64,
    /// Attention edit applied at every expert layer and step (π0.5 only).
    pub intervention: Option<Intervention>,
    /// Extra denoising steps to capture besides the one a strategy asks for.
    pub extra_capture: StepSelection,
    /// How real-time chunking shapes its guidance when a remainder is given (lerobot's
    /// `RTCConfig` defaults unless set).
    pub rtc: RtcSettings,
    load_warnings: Vec<String>,
}

impl RobotPolicy {
    /// Loads a checkpoint of either family (its `config.json` tells which) with its tokenizer
    /// (π0.5: `tokenizer.json`, else openpi's `paligemma_tokenizer.model`, in the checkpoint
    /// unless given; GR00T: the Eagle processor directory), its normalisation stats and the
    /// model. The tokenizer is read first, so a missing one is reported before gigabytes of
    /// weights load.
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
    /// Frames are resized as the checkpoint's producer does (π0.5: lerobot inside its model,
    /// openpi in its client; GR00T: torchvision's antialiased bicubic).
    pub fn load_with(
        dir: &Path,
        options: &LoadOptions,
        precision: Precision,
        device: &Device,
    ) -> Result<Self> {
        let (family, load_warnings) =
            (family_of(dir)?.load_policy)(dir, options, precision, device)?;
        Ok(Self {
            family,
            next_seed: 0,
            intervention: None,
            extra_capture: StepSelection::None,
            rtc: RtcSettings::default(),
            load_warnings,
        })
    }

    /// The network, for what is not about the robot (encode passes, its family).
    pub fn model(&self) -> &dyn Network {
        self.family.network()
    }

    /// What the policy takes and gives.
    pub fn spec(&self) -> &PolicySpec {
        self.family.spec()
    }

    pub fn action_dim(&self) -> usize {
        self.spec().action_dim
    }

    /// The state length this checkpoint requires, where its stats (or config) fix it.
    pub fn required_state_dim(&self) -> Option<usize> {
        self.spec().required_state_dim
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
        self.spec().camera_names()
    }

    /// Preprocesses an observation into the model's inputs.
    pub fn prepare(&self, observation: &Observation) -> Result<(ModelInputs, Vec<String>)> {
        self.family.prepare(observation)
    }

    /// Predicts one chunk; `noise` (B, chunk, action width) overrides the seeded draw.
    pub fn predict_chunk(
        &mut self,
        observation: &Observation,
        request: &ChunkRequest,
        noise: Option<Tensor>,
    ) -> Result<RobotChunk> {
        self.predict_chunk_guided(observation, request, noise, None)
    }

    /// [`RobotPolicy::predict_chunk`] guided by real-time chunking toward `remainder`: the
    /// previous chunk's unexecuted actions in the robot's units (rows × action_dim), mapped
    /// back into the model's space with the checkpoint's own stats, and how many of them
    /// will have run by the time this chunk arrives ([`vla_core::rtc`]).
    pub fn predict_chunk_guided(
        &mut self,
        observation: &Observation,
        request: &ChunkRequest,
        noise: Option<Tensor>,
        remainder: Option<(&[f32], usize)>,
    ) -> Result<RobotChunk> {
        let (inputs, warnings) = self.family.prepare(observation)?;
        let spec = self.family.spec();
        let model = self.family.network();
        let samples = request.samples.max(1);
        let noise = match noise {
            Some(noise) => noise,
            None => {
                let seed = self.next_seed;
                self.next_seed = self.next_seed.wrapping_add(1);
                standard_normal(
                    seed,
                    (samples, spec.chunk_size, spec.action_width),
                    model.device(),
                )?
            }
        };
        let mut capture = self.extra_capture.clone();
        if let Some(step) = request.capture_step {
            capture = capture.with(step);
        }
        let rtc = match remainder {
            None => None,
            Some((actions, delay)) => {
                let dim = spec.action_dim;
                if actions.is_empty() || !actions.len().is_multiple_of(dim) {
                    return Err(PolicyError::Input(format!(
                        "the RTC remainder holds {} values: expected rows of this checkpoint's \
                         {dim} actions",
                        actions.len()
                    )));
                }
                let model_space = self.family.to_model(actions, observation)?;
                let rows = model_space.len() / dim;
                let remainder = Tensor::from_vec(model_space, (rows, dim), model.device())?;
                Some(RtcGuide {
                    remainder,
                    delay,
                    settings: self.rtc,
                })
            }
        };
        let options = SampleOptions {
            num_steps: None,
            capture,
            intervention: self.intervention,
            rtc,
        };
        let sampled = sample_chunks(model, &inputs, &noise, &options)?;
        let samples = sampled
            .rows
            .iter()
            .map(|row| self.family.to_robot(row, observation))
            .collect::<Result<Vec<_>>>()?;
        let sample = sampled.sample;
        Ok(RobotChunk {
            actions: mean_of_samples(&samples),
            action_dim: spec.action_dim,
            samples,
            attention: sample.attention,
            extra_attention: sample.extra_attention,
            warnings,
        })
    }
}

/// The asynchronous runner's policy: under RTC it hands over the remainder (robot units) and
/// the delay, which become the chunk's guidance.
impl RealtimePolicy for RobotPolicy {
    type Observation = Observation;
    type Error = PolicyError;

    fn predict(
        &mut self,
        observation: &Observation,
        request: &ChunkRequest,
        guide: Option<&Remainder>,
    ) -> Result<PredictedChunk> {
        let remainder = guide.map(|g| (&g.actions[..], g.delay));
        let chunk = self.predict_chunk_guided(observation, request, None, remainder)?;
        strategy_chunk(
            chunk.samples,
            chunk.action_dim,
            chunk.attention.as_ref(),
            request,
        )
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
        RealtimePolicy::predict(self, observation, request, None)
    }
}
