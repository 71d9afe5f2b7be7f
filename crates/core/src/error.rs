use std::path::PathBuf;

use vla_text::escape_controls;

/// Why a checkpoint could not be used. Every variant names the file, and the tensor where
/// there is one, so the message alone tells the user what to fix.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a valid safetensors file ({})", escape_controls(.reason))]
    NotSafetensors { path: PathBuf, reason: String },
    #[error("{path} not found: write openpi's five fields there, e.g. {{\"action_dim\": 32, \"action_horizon\": 50, \"paligemma_variant\": \"gemma_2b\", \"action_expert_variant\": \"gemma_300m\", \"precision\": \"float32\"}} with your training config's action_horizon (openpi's scripts/train_pytorch.py saves none; its converter writes this), or point --model at a lerobot or converted checkpoint")]
    NoConfig { path: PathBuf },
    #[error("{path}: invalid config: {}", escape_controls(.reason))]
    BadConfig { path: PathBuf, reason: String },
    #[error("{path}: unknown {field} `{}` (known: {known})", escape_controls(.variant))]
    UnknownVariant {
        path: PathBuf,
        field: &'static str,
        variant: String,
        known: &'static str,
    },
    #[error("{dir}: no model.safetensors or model.safetensors.index.json")]
    NoWeights { dir: PathBuf },
    #[error("{dir}: holds a PEFT adapter only (adapter_config.json, no model weights): merge it into its base model first (peft: `PeftModel.from_pretrained(base, dir).merge_and_unload()`, then save_pretrained) and point --model at the merged checkpoint")]
    PeftAdapter { dir: PathBuf },
    #[error("{path}: no {model} tensors (expected names starting with {expected})")]
    NotTheModel {
        path: PathBuf,
        model: &'static str,
        expected: String,
    },
    #[error("{path}: no token embedding: neither `{embed_tokens}` nor the tied `{lm_head}` is in the file; the checkpoint is incomplete (re-download or re-export it)")]
    NoEmbedding {
        path: PathBuf,
        embed_tokens: String,
        lm_head: String,
    },
    #[error("{path}: missing tensor `{tensor}`")]
    MissingTensor { path: PathBuf, tensor: String },
    #[error("{path}: tensor `{tensor}` has shape {actual:?}, expected {expected:?}")]
    WrongShape {
        path: PathBuf,
        tensor: String,
        expected: Vec<usize>,
        actual: Vec<usize>,
    },
    #[error("{path}: tensor `{tensor}` has dtype {dtype}, expected F32, BF16 or F16")]
    WrongDtype {
        path: PathBuf,
        tensor: String,
        dtype: String,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("invalid input: {0}")]
    Input(String),
    /// What the robot sent could not be preprocessed (image, prompt, state, stats, actions),
    /// typed as the preprocessing crate reports it. Not a `source`: the message already holds
    /// the cause's text, which anyhow's `{:#}` would otherwise print a second time.
    #[error("invalid input: {0}")]
    Preprocess(vla_preprocess::PreprocessError),
    #[error("{path}: {reason}")]
    InputFile { path: PathBuf, reason: String },
    #[error("tensor computation failed: {0}")]
    Tensor(#[from] candle_core::Error),
}

impl From<vla_preprocess::PreprocessError> for PolicyError {
    fn from(e: vla_preprocess::PreprocessError) -> Self {
        PolicyError::Preprocess(e)
    }
}

pub type Result<T, E = PolicyError> = std::result::Result<T, E>;
