//! What every family's preprocessing shares: the robot's observation, the load options, what
//! a loaded policy takes and gives ([`PolicySpec`]), and the [`FamilyPolicy`] interface each
//! family (`pi05.rs`, `groot.rs`) implements for [`RobotPolicy`](crate::RobotPolicy).

use std::path::PathBuf;

use vla_policy::config::CameraFeature;
use vla_policy::PolicyError;
use vla_preprocess::{PromptFormat, RgbImage};

use crate::family::{Family, Model, ModelInputs};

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

/// What loading takes besides the checkpoint directory, for what its files leave open.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// A tokenizer to use instead of the checkpoint's own (see [`RobotPolicy::load`]): for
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
    pub family: Family,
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
    pub(crate) fn check_state_len(&self, len: usize) -> Result<()> {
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
pub(crate) trait FamilyPolicy: Send {
    fn model(&self) -> &Model;
    fn spec(&self) -> &PolicySpec;
    /// The network's inputs for `observation`, with non-fatal warnings (prompt truncated, …).
    fn prepare(&self, observation: &Observation) -> Result<(ModelInputs, Vec<String>)>;
    /// One sampled chunk (chunk × action width, normalised) in the robot's units
    /// (chunk × action_dim).
    fn to_robot(&self, row: &[f32], observation: &Observation) -> Result<Vec<f32>>;
}

/// The slot of the camera a robot calls `name` (see [`CameraFeature::is_called`]).
pub(crate) fn camera_slot(cameras: &[CameraFeature], name: &str) -> Result<usize> {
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

pub(crate) fn preprocess_error(e: vla_preprocess::PreprocessError) -> PolicyError {
    PolicyError::Input(e.to_string())
}
