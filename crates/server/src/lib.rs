//! openpi-compatible websocket policy server for the Rust π0.5 engine.
//!
//! Existing openpi clients (`openpi_client.websocket_client_policy.WebsocketClientPolicy`)
//! connect unchanged. No async runtime: std threads + sync `tungstenite`.
//!
//! ```no_run
//! # // FakePolicy: feature `test-support` (this crate's tests, examples and doctests have it).
//! use vla_server::{serve, FakePolicy, ServeConfig, ShutdownHandle};
//! let shutdown = ShutdownHandle::new();
//! shutdown.install_signal_handler()?;
//! serve(FakePolicy::default(), ServeConfig::new("127.0.0.1", 8000), shutdown)?;
//! # Ok::<(), vla_server::ServeError>(())
//! ```

pub mod codec;
/// A deterministic stand-in policy for tests, examples and client bring-up (feature
/// `test-support`; not part of the API).
#[cfg(feature = "test-support")]
pub mod fake;
mod health;
pub mod observation;
pub mod protocol;
mod server;

pub use codec::{DType, NdArray, Value};
#[cfg(feature = "test-support")]
pub use fake::FakePolicy;
pub use observation::{Image, ImageLayout, ObservationError, WireObservation};
pub use protocol::{close_code, InputFeature, Metadata, PolicyReply, RequestError, ServedPolicy};
pub use server::{
    serve, ServeConfig, ServeError, ServeStats, Server, ShutdownHandle, DEFAULT_MAX_CONNECTIONS,
    DEFAULT_MAX_MESSAGE_BYTES, DEFAULT_MAX_PENDING_REQUESTS, DEFAULT_MAX_PIPELINED_REQUESTS,
    DEFAULT_PORT,
};
