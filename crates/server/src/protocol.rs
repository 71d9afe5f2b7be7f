//! The openpi websocket policy protocol: what the server sends and the trait
//! the server drives.
//!
//! 1. On connect the server sends one binary frame: the msgpack metadata map.
//! 2. Each client binary frame is a msgpack observation map; the server answers
//!    with one binary frame: `{"actions": <f4 [chunk, dim]>, "execution_horizon": int,
//!    "policy_timing": {...}, "server_timing": {"infer_ms": f, "prev_total_ms": f}}`.
//!    `prev_total_ms` (total time of the previous request on this connection,
//!    including send) is absent on a connection's first reply, exactly like openpi.
//! 3. On an error the server sends one text frame with a one-line reason and
//!    closes with an error close code (see [`close_code`]). openpi's client raises
//!    `RuntimeError` on a text reply.

use crate::codec::{self, NdArray, Value};
use crate::observation::{ObservationError, WireObservation};

/// Close codes the server uses (RFC 6455 §7.4.1).
pub mod close_code {
    /// Server shutting down.
    pub const GOING_AWAY: u16 = 1001;
    /// WebSocket protocol violation by the peer.
    pub const PROTOCOL_ERROR: u16 = 1002;
    /// A text frame where a binary msgpack frame was expected.
    pub const UNSUPPORTED_DATA: u16 = 1003;
    /// Undecodable msgpack, or an observation that does not fit the checkpoint.
    pub const INVALID_PAYLOAD: u16 = 1007;
    /// Message above `max_message_bytes`.
    pub const MESSAGE_TOO_BIG: u16 = 1009;
    /// The policy failed (what openpi sends for every error).
    pub const INTERNAL_ERROR: u16 = 1011;
    /// The server is busy (queue or pipelining bound reached); the request was not run.
    pub const TRY_AGAIN_LATER: u16 = 1013;
}

/// One input the policy expects; advertised in the metadata so clients can check.
#[derive(Debug, Clone, PartialEq)]
pub struct InputFeature {
    /// Checkpoint feature name, e.g. `observation.images.base`, `observation.state`, `prompt`.
    pub name: String,
    /// numpy dtype name the server prefers (`uint8`, `float32`, `str`).
    pub dtype: String,
    /// Expected shape (empty for scalars/strings).
    pub shape: Vec<usize>,
}

impl InputFeature {
    pub fn new(name: impl Into<String>, dtype: impl Into<String>, shape: Vec<usize>) -> Self {
        InputFeature {
            name: name.into(),
            dtype: dtype.into(),
            shape,
        }
    }
}

/// Sent once per connection as the msgpack metadata map.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Metadata {
    pub model_name: String,
    pub chunk_size: usize,
    pub action_dim: usize,
    /// How many actions of each chunk the client should execute before re-querying.
    pub execution_horizon: usize,
    pub input_features: Vec<InputFeature>,
    /// Anything else (e.g. `reset_pose`), appended verbatim.
    pub extra: Vec<(String, Value)>,
}

impl Metadata {
    /// The msgpack map: `model_name, chunk_size, action_dim, execution_horizon,
    /// input_features {name: {dtype, shape}}, server`, then `extra`.
    pub fn to_value(&self) -> Value {
        let features = Value::Map(
            self.input_features
                .iter()
                .map(|f| {
                    let shape = Value::Array(f.shape.iter().map(|&d| Value::from(d)).collect());
                    (
                        f.name.clone(),
                        Value::map([("dtype", Value::from(f.dtype.as_str())), ("shape", shape)]),
                    )
                })
                .collect(),
        );
        let mut m = vec![
            (
                "model_name".to_string(),
                Value::from(self.model_name.as_str()),
            ),
            ("chunk_size".to_string(), Value::from(self.chunk_size)),
            ("action_dim".to_string(), Value::from(self.action_dim)),
            (
                "execution_horizon".to_string(),
                Value::from(self.execution_horizon),
            ),
            ("input_features".to_string(), features),
            (
                "server".to_string(),
                Value::from(concat!("vla-server ", env!("CARGO_PKG_VERSION"))),
            ),
        ];
        m.extend(self.extra.iter().cloned());
        Value::Map(m)
    }
}

/// What a policy returns for one observation.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyReply {
    /// Row-major `chunk_size × action_dim`.
    pub actions: Vec<f32>,
    pub chunk_size: usize,
    pub action_dim: usize,
    pub execution_horizon: usize,
    /// The policy's own timing breakdown in ms (sent as `policy_timing`);
    /// when empty the server sends `{"infer_ms": <measured>}` like openpi.
    pub policy_timing: Vec<(String, f64)>,
    /// Extra reply entries, appended verbatim.
    pub extra: Vec<(String, Value)>,
}

impl PolicyReply {
    /// `execution_horizon` defaults to the whole chunk.
    pub fn new(actions: Vec<f32>, chunk_size: usize, action_dim: usize) -> Self {
        PolicyReply {
            actions,
            chunk_size,
            action_dim,
            execution_horizon: chunk_size,
            policy_timing: vec![],
            extra: vec![],
        }
    }

    pub fn with_execution_horizon(mut self, h: usize) -> Self {
        self.execution_horizon = h;
        self
    }

    /// Check shape consistency and finiteness (a NaN action must never reach a robot).
    pub fn validate(&self) -> Result<(), RequestError> {
        let want = self.chunk_size.checked_mul(self.action_dim);
        if want != Some(self.actions.len()) || self.actions.is_empty() {
            return Err(RequestError::Internal(format!(
                "policy returned {} action values for a {}x{} chunk",
                self.actions.len(),
                self.chunk_size,
                self.action_dim
            )));
        }
        if let Some(i) = self.actions.iter().position(|a| !a.is_finite()) {
            return Err(RequestError::Internal(format!(
                "policy produced a non-finite action at step {} dim {}",
                i / self.action_dim,
                i % self.action_dim
            )));
        }
        if self.execution_horizon == 0 || self.execution_horizon > self.chunk_size {
            return Err(RequestError::Internal(format!(
                "execution_horizon {} outside 1..={}",
                self.execution_horizon, self.chunk_size
            )));
        }
        Ok(())
    }
}

/// A failed inference. The message is sent to the client as one line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RequestError {
    /// The observation does not fit the checkpoint (close code 1007).
    #[error("{0}")]
    BadObservation(String),
    /// The model failed (close code 1011).
    #[error("{0}")]
    Internal(String),
}

impl From<ObservationError> for RequestError {
    fn from(e: ObservationError) -> Self {
        RequestError::BadObservation(e.to_string())
    }
}

impl RequestError {
    pub fn close_code(&self) -> u16 {
        match self {
            RequestError::BadObservation(_) => close_code::INVALID_PAYLOAD,
            RequestError::Internal(_) => close_code::INTERNAL_ERROR,
        }
    }
}

/// The model the server drives. Inference is serialised on one worker thread,
/// so `infer` takes `&mut self` and the policy needs only `Send`.
pub trait ServedPolicy: Send {
    /// Called once when the server starts; sent to every client on connect.
    fn metadata(&self) -> Metadata;
    /// One observation → one action chunk. Use the [`WireObservation`] accessors and `?`:
    /// their errors become [`RequestError::BadObservation`].
    fn infer(&mut self, obs: &WireObservation) -> Result<PolicyReply, RequestError>;
}

impl<P: ServedPolicy + ?Sized> ServedPolicy for Box<P> {
    fn metadata(&self) -> Metadata {
        (**self).metadata()
    }
    fn infer(&mut self, obs: &WireObservation) -> Result<PolicyReply, RequestError> {
        (**self).infer(obs)
    }
}

/// Server-side timings of one request, in ms.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ServerTiming {
    /// Wall time of `ServedPolicy::infer`.
    pub infer_ms: f64,
    /// Time spent waiting for other clients' inference.
    pub queue_ms: f64,
    /// Total time of the previous request on this connection (absent on the first).
    pub prev_total_ms: Option<f64>,
}

/// Encode a (validated) reply frame.
pub fn encode_reply(reply: &PolicyReply, timing: &ServerTiming) -> Result<Vec<u8>, RequestError> {
    let actions = NdArray::from_f32(vec![reply.chunk_size, reply.action_dim], &reply.actions)
        .map_err(RequestError::Internal)?;
    let policy_timing = if reply.policy_timing.is_empty() {
        vec![("infer_ms".to_string(), Value::Float(timing.infer_ms))]
    } else {
        reply
            .policy_timing
            .iter()
            .map(|(k, v)| (k.clone(), Value::Float(*v)))
            .collect()
    };
    let mut server_timing = vec![
        ("infer_ms".to_string(), Value::Float(timing.infer_ms)),
        ("queue_ms".to_string(), Value::Float(timing.queue_ms)),
    ];
    if let Some(p) = timing.prev_total_ms {
        server_timing.push(("prev_total_ms".to_string(), Value::Float(p)));
    }
    let mut m = vec![
        ("actions".to_string(), Value::NdArray(actions)),
        (
            "execution_horizon".to_string(),
            Value::from(reply.execution_horizon),
        ),
        ("policy_timing".to_string(), Value::Map(policy_timing)),
        ("server_timing".to_string(), Value::Map(server_timing)),
    ];
    m.extend(reply.extra.iter().cloned());
    codec::encode(&Value::Map(m)).map_err(|e| RequestError::Internal(e.to_string()))
}
