//! One error type for everything that can go wrong with user-supplied input.
//! Messages are one line and say what to fix, because they end up in robot
//! operator logs and websocket error replies.

use std::path::PathBuf;

use vla_text::escape_controls;

#[derive(Debug, thiserror::Error)]
pub enum PreprocessError {
    #[error("cannot read image {path}: {reason}")]
    UnreadableImage { path: PathBuf, reason: String },

    #[error("cannot decode image bytes: {0} (supported: PNG, JPEG, BMP)")]
    UndecodableImage(String),

    #[error("image buffer has {got} bytes but {width}x{height}x3 uint8 needs {expected}")]
    ImageBufferSize {
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },

    #[error("image {width}x{height} cannot be resized with padding to {target_width}x{target_height}: one side would shrink to 0 pixels")]
    DegenerateResize {
        width: usize,
        height: usize,
        target_width: usize,
        target_height: usize,
    },

    #[error("state has {got} values, expected {expected} ({origin})")]
    StateLength {
        expected: usize,
        got: usize,
        origin: String,
    },

    #[error("state[{index}] is {value}; every state value must be a finite number")]
    NonFiniteState { index: usize, value: f32 },

    #[error("prompt is empty (only whitespace); send the task instruction text")]
    EmptyPrompt,

    #[error("cannot load tokenizer {path}: {}", escape_controls(.reason))]
    Tokenizer { path: PathBuf, reason: String },

    #[error("cannot load SentencePiece model {path}: {source}")]
    SentencePiece {
        path: PathBuf,
        source: crate::sentencepiece::error::SpmError,
    },

    #[error("tokenizer failed to encode the prompt: {}", escape_controls(.0))]
    Encode(String),

    #[error("{dir}: openpi norm stats for several robots ({candidates}): pass --asset-id NAME to pick one")]
    AmbiguousAsset { dir: PathBuf, candidates: String },

    #[error("{dir}: no assets/{asset}/norm_stats.json (this checkpoint has: {candidates})")]
    UnknownAsset {
        dir: PathBuf,
        asset: String,
        candidates: String,
    },

    #[error("bad stats file {file}: key `{}`: {}", escape_controls(.key), escape_controls(.reason))]
    BadStats {
        file: PathBuf,
        key: String,
        reason: String,
    },

    #[error("action chunk has {got} values, not a whole number of rows of {model_dim}; action_dim {action_dim} must also be <= {model_dim}")]
    ActionChunkShape {
        got: usize,
        model_dim: usize,
        action_dim: usize,
    },

    #[error("action_dim {action_dim} does not match the {stats_dim} action stats in {origin}")]
    ActionDim {
        action_dim: usize,
        stats_dim: usize,
        origin: String,
    },
}

pub type Result<T> = std::result::Result<T, PreprocessError>;

/// A non-fatal problem the caller should print (e.g. missing stats, truncated prompt).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Warning(pub String);

impl std::fmt::Display for Warning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
