use std::path::PathBuf;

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
    #[error("{path}: no π0.5 tensors (expected names starting with `model.paligemma_with_expert.` or `paligemma_with_expert.`)")]
    NotPi05 { path: PathBuf },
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

/// Text taken from a file (JSON keys and values a parser quotes) on one line: a newline in a
/// key would otherwise split the message, which goes to logs and websocket replies.
fn escape_controls(text: &str) -> String {
    text.chars()
        .map(|c| match c.is_control() {
            true => c.escape_default().to_string(),
            false => c.to_string(),
        })
        .collect()
}

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("invalid input: {0}")]
    Input(String),
    #[error("{path}: {reason}")]
    InputFile { path: PathBuf, reason: String },
    #[error("tensor computation failed: {0}")]
    Tensor(#[from] candle_core::Error),
}

pub type Result<T, E = PolicyError> = std::result::Result<T, E>;
