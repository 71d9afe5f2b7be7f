//! The family seam: what the robot layer, the command line and the server call, so that none of
//! them names a family. Each family crate implements [`Network`] (raw inputs, encode once,
//! sample with capture) and [`FamilyPolicy`] (its preprocessing around the network) and
//! describes itself with a [`Family`]; `vla-robot` lists the families and picks the one whose
//! [`Family::claims`] accepts a checkpoint's `config.json`.
//!
//! A family's own input and encoding types cross the seam as [`ModelInputs`] and [`Encoded`]
//! (type-erased); only the family that made one can read it back, and handing one to another
//! family is an error, not a panic.

use std::any::Any;
use std::path::{Path, PathBuf};
use std::time::Duration;

use candle_core::{Device, Tensor};
use vla_preprocess::{PromptFormat, RgbImage};

use crate::capture::{AttentionCapture, Intervention};
use crate::error::{PolicyError, Result};
use crate::features::CameraFeature;
use crate::flow::SampleOptions;
use crate::precision::Precision;

/// One model family: its name, how to recognise its checkpoints, and its loaders.
pub struct Family {
    /// Shown to users (`vla bench`, errors): "π0.5", "GR00T N1.5".
    pub name: &'static str,
    /// Whether a checkpoint's parsed `config.json` is this family's. Families are asked in
    /// `vla-robot`'s order; the first that claims a config loads it.
    pub claims: fn(&serde_json::Value) -> bool,
    /// The network alone (`vla infer --inputs`, `vla bench`). `extra_config` is a file the
    /// checkpoint may lack (GR00T: Eagle 2.5's `config.json`); a family that needs none
    /// ignores it.
    pub load_network: LoadNetwork,
    /// The network with its preprocessing, for a robot: the policy and its load warnings.
    pub load_policy: LoadPolicy,
}

/// [`Family::load_network`]: (checkpoint dir, extra config, precision, device).
pub type LoadNetwork = fn(&Path, Option<&Path>, Precision, &Device) -> Result<Box<dyn Network>>;

/// [`Family::load_policy`]: the policy and its load warnings.
pub type LoadPolicy =
    fn(&Path, &LoadOptions, Precision, &Device) -> Result<(Box<dyn FamilyPolicy>, Vec<String>)>;

impl std::fmt::Debug for Family {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name)
    }
}

/// One observation as a family's network takes it (after its preprocessing).
pub struct ModelInputs(Box<dyn Any + Send + Sync>);

/// What encoding one observation produced, reused by every sample drawn from it.
pub struct Encoded(Box<dyn Any + Send + Sync>);

macro_rules! erased {
    ($name:ident, $what:literal) => {
        impl $name {
            pub fn new<T: Any + Send + Sync>(value: T) -> Self {
                Self(Box::new(value))
            }

            /// The family's own value, or an error naming the family when `self` was made by
            /// another one.
            pub fn get<T: Any>(&self, family: &str) -> Result<&T> {
                self.0.downcast_ref::<T>().ok_or_else(|| {
                    PolicyError::Input(format!(
                        "these {} were made for another model family than this {family} checkpoint",
                        $what
                    ))
                })
            }
        }
    };
}
erased!(ModelInputs, "inputs");
erased!(Encoded, "encoded inputs");

/// A raw-inputs file: the network's inputs and the noise the file fixes, if any.
pub struct RawModelInputs {
    pub inputs: ModelInputs,
    pub noise: Option<Tensor>,
}

/// What one family's sampling produced.
#[derive(Debug, Clone)]
pub struct ModelSample {
    /// (B, chunk, action width).
    pub actions: Tensor,
    /// The captured steps' attention of the action queries, over the family's logical keys.
    pub attention: Option<AttentionCapture>,
    /// Further captured attention under its own name, for `--dump-attention`: GR00T's
    /// cross-attention to the vision-language features, (steps, blocks, heads, tokens, VL
    /// tokens).
    pub extra_attention: Vec<(String, Vec<usize>, Vec<f32>)>,
    /// Time spent recording attention: the whole cost capture adds (the expert computes its
    /// attention probabilities either way).
    pub capture_time: Duration,
}

/// A loaded network of any family behind one interface.
pub trait Network: Send + Sync {
    /// The family's name ([`Family::name`]).
    fn family(&self) -> &'static str;
    /// Actions per chunk (the prediction horizon p).
    fn chunk_size(&self) -> usize;
    /// The width of the model's action rows (the noise's last dimension).
    fn action_width(&self) -> usize;
    /// Denoising steps per chunk.
    fn num_steps(&self) -> usize;
    /// The side of the square frames the vision tower takes.
    fn image_size(&self) -> usize;
    fn device(&self) -> &Device;
    /// How many observations this network has encoded (prefix or backbone passes).
    fn encode_passes(&self) -> usize;
    /// The names of the attention key blocks before the actions, for drawing, and their
    /// title: π0.5's cameras and "vision | language", GR00T's state and future tokens.
    fn context_keys(&self) -> (Vec<String>, &'static str);
    /// This family's raw-inputs file (`vla infer --inputs`).
    fn load_inputs(&self, path: &Path) -> Result<RawModelInputs>;
    /// The cameras through the vision tower alone, for timing the vision share of a chunk.
    fn embed_images(&self, inputs: &ModelInputs) -> Result<()>;
    /// The once-per-observation part (π0.5's prefix pass, GR00T's backbone).
    fn encode(&self, inputs: &ModelInputs) -> Result<Encoded>;
    /// Refuses an attention intervention this network has no keys for.
    fn check_intervention(&self, intervention: Option<&Intervention>) -> Result<()>;
    /// Chunks from `noise` (B, chunk, action width), one per row, from one encoding.
    fn sample(
        &self,
        encoded: &Encoded,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<ModelSample>;
}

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

/// What loading takes besides the checkpoint directory, for what its files leave open.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// A tokenizer to use instead of the checkpoint's own (see `vla_robot::RobotPolicy::load`): for
    /// π0.5 a tokenizer file, for GR00T the Eagle processor directory (or its tokenizer.json).
    pub tokenizer: Option<PathBuf>,
    /// openpi's normalisation stats of this robot (`assets/<asset_id>/norm_stats.json`),
    /// for checkpoints that hold several.
    pub asset_id: Option<String>,
    /// How the prompt is written; the files cannot tell (see [`PromptFormat`]).
    pub prompt_format: PromptFormat,
}

/// What a loaded policy takes and gives, whichever its family.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySpec {
    /// The family's name ([`Family::name`]).
    pub family: &'static str,
    /// The checkpoint's cameras, in the order the model takes them.
    pub cameras: Vec<CameraFeature>,
    /// The side of the square frames the vision tower takes.
    pub image_size: usize,
    /// Actions per chunk (the prediction horizon p).
    pub chunk_size: usize,
    /// The width of the model's action rows (the noise's last dimension).
    pub action_width: usize,
    /// The robot's action width, after un-normalisation.
    pub action_dim: usize,
    /// The state length the checkpoint requires (its stats fix it).
    pub required_state_dim: Option<usize>,
    /// The longest state it takes, where only a bound is known.
    pub max_state_dim: Option<usize>,
    /// π0.5 masks a camera not given; GR00T's prompt has one image per camera, so it needs all.
    pub every_camera_required: bool,
}

impl PolicySpec {
    /// The checkpoint's camera feature names, in slot order.
    pub fn camera_names(&self) -> Vec<String> {
        self.cameras.iter().map(|c| c.name.clone()).collect()
    }

    /// A state of `len` values against what the checkpoint requires or allows.
    pub fn check_state_len(&self, len: usize) -> Result<()> {
        match (self.required_state_dim, self.max_state_dim) {
            (Some(expected), _) if len != expected => Err(PolicyError::Input(format!(
                "state has {len} values, this checkpoint expects {expected}"
            ))),
            (None, Some(most)) if len > most => Err(PolicyError::Input(format!(
                "state has {len} values, this checkpoint takes at most {most}"
            ))),
            _ => Ok(()),
        }
    }
}

/// One family's preprocessing around its network: observation in, network inputs out, and
/// each sampled row back to the robot's units.
pub trait FamilyPolicy: Send {
    fn network(&self) -> &dyn Network;
    fn spec(&self) -> &PolicySpec;
    /// The network's inputs for `observation`, with non-fatal warnings (prompt truncated, …).
    fn prepare(&self, observation: &Observation) -> Result<(ModelInputs, Vec<String>)>;
    /// One sampled chunk (chunk × action width, normalised) in the robot's units
    /// (chunk × action_dim).
    fn to_robot(&self, row: &[f32], observation: &Observation) -> Result<Vec<f32>>;
    /// The inverse of [`FamilyPolicy::to_robot`] for rows of actions in the robot's units
    /// (rows × action_dim): the model's normalised space (rows × action_dim), relative
    /// actions re-anchored on this observation's state — what an RTC remainder given in the
    /// robot's units becomes.
    fn to_model(&self, actions: &[f32], observation: &Observation) -> Result<Vec<f32>>;
}

/// The slot of the camera a robot calls `name` (see [`CameraFeature::is_called`]).
pub fn camera_slot(cameras: &[CameraFeature], name: &str) -> Result<usize> {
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

/// A preprocessing failure as the policy's typed error (kept for `map_err` at call sites).
pub fn preprocess_error(e: vla_preprocess::PreprocessError) -> PolicyError {
    PolicyError::Preprocess(e)
}
