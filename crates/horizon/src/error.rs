//! The crate's single error type. Every message says what was wrong *and* what
//! the caller should do about it, because these errors usually surface in a
//! robot log far away from the code that built the capture.

use std::fmt;

/// Where in the attention input a bad weight sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightLocation {
    /// In a full capture: `(layer, head, action query, key)`; `key` indexes
    /// the full key axis (prefix keys included).
    Capture {
        layer: usize,
        head: usize,
        query: usize,
        key: usize,
    },
    /// In an already-reduced `p×p` matrix.
    Matrix { row: usize, col: usize },
}

impl fmt::Display for WeightLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WeightLocation::Capture {
                layer,
                head,
                query,
                key,
            } => write!(
                f,
                "layer {layer}, head {head}, action query {query}, key {key}"
            ),
            WeightLocation::Matrix { row, col } => write!(f, "row {row}, column {col}"),
        }
    }
}

/// Everything that can go wrong in this crate (except policy errors, which the
/// runner wraps in [`crate::runner::RunnerError`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HorizonError {
    #[error("prediction horizon p = {p} is too small: AutoHorizon needs at least 2 action tokens (the entropy is divided by log p)")]
    HorizonTooShort { p: usize },

    #[error(
        "attention capture shape has layers = {layers}, heads = {heads}; both must be at least 1"
    )]
    EmptyCapture { layers: usize, heads: usize },

    #[error("attention capture has {keys} keys but {actions} action queries; the last p keys must be the action keys, so keys >= p")]
    TooFewKeys { actions: usize, keys: usize },

    #[error("attention capture holds {actual} values but shape (layers={layers}, heads={heads}, actions={actions}, keys={keys}) needs {expected}; pass only the action-query rows of every layer and head, flattened row-major")]
    CaptureLengthMismatch {
        layers: usize,
        heads: usize,
        actions: usize,
        keys: usize,
        expected: usize,
        actual: usize,
    },

    #[error("attention capture shape (layers={layers}, heads={heads}, actions={actions}, keys={keys}) overflows usize")]
    CaptureTooLarge {
        layers: usize,
        heads: usize,
        actions: usize,
        keys: usize,
    },

    #[error("reduced attention matrix holds {actual} values; a {p}x{p} matrix needs {expected} (row-major)")]
    MatrixLengthMismatch {
        p: usize,
        expected: usize,
        actual: usize,
    },

    #[error("non-finite attention weight {value} at {location}; check the capture hook (softmax overflow or an uninitialised buffer)")]
    NonFiniteWeight {
        location: WeightLocation,
        value: f32,
    },

    #[error("negative attention weight {value} at {location}; capture the post-softmax probabilities, not the logits")]
    NegativeWeight {
        location: WeightLocation,
        value: f32,
    },

    #[error("action query row {row} puts zero total weight on the action keys, so it cannot be row-normalised; check that the last p keys of the capture really are the action tokens")]
    ZeroRowSum { row: usize },

    #[error("entropy quantile q = {q} must be a number in [0, 1] (the paper uses 0.9)")]
    QuantileOutOfRange { q: f64 },

    #[error("plateau threshold tau = {tau} must be finite (the paper uses 0.3)")]
    NonFiniteThreshold { tau: f64 },

    #[error("{strategy} needs {needs}")]
    InvalidParameter {
        strategy: &'static str,
        needs: &'static str,
    },

    #[error("predicted chunk holds {actual} action values but claims {prediction_horizon} actions of dimension {action_dim} (needs {expected}, row-major)")]
    ChunkShapeMismatch {
        prediction_horizon: usize,
        action_dim: usize,
        expected: usize,
        actual: usize,
    },

    #[error("predicted chunk is empty (prediction horizon {prediction_horizon}, action dimension {action_dim}); a chunk needs at least one action of at least one dimension")]
    EmptyChunk {
        prediction_horizon: usize,
        action_dim: usize,
    },

    #[error("sampled chunk {index} holds {actual} values but the chunk shape needs {expected}; every sample must be a p×d row-major chunk like `actions`")]
    SampleShapeMismatch {
        index: usize,
        expected: usize,
        actual: usize,
    },

    #[error("AutoHorizon needs the attention capture, but the predicted chunk has none; make the policy honour ChunkRequest::capture_step")]
    MissingAttention,

    #[error("attention covers {attention_p} action tokens but the chunk has {chunk_p} actions; capture the action self-attention of this very chunk")]
    AttentionChunkMismatch { attention_p: usize, chunk_p: usize },

    #[error("UncertaintyProxy needs at least 2 sampled chunks in PredictedChunk::samples (it requested {requested}), got {got}; make the policy honour ChunkRequest::samples")]
    MissingSamples { requested: usize, got: usize },

    #[error("control_dt = {control_dt} must be a positive, finite number of seconds")]
    InvalidControlDt { control_dt: f64 },

    #[error("action sequence holds {len} values, which is not a whole number of actions of dimension {action_dim}")]
    ActionSequenceShape { len: usize, action_dim: usize },

    #[error("joint range {start}..{end} does not fit in actions of dimension {action_dim}")]
    JointRangeOutOfBounds {
        start: usize,
        end: usize,
        action_dim: usize,
    },
}
