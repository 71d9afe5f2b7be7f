//! The blocking server: one accept loop, one thread per connection, one
//! inference worker that owns the policy (FIFO queue, so concurrent clients
//! are served in turn, never concurrently; bounded, so a storm is refused with
//! a reason instead of growing without limit).
//!
//! Shared settings and state live in `config`; `listener` runs the accept
//! loop, `connection` serves one client, `worker` runs the policy. This module
//! only gathers the public names.

mod config;
mod connection;
mod listener;
mod worker;

pub use config::{
    ServeConfig, ServeError, ServeStats, ShutdownHandle, DEFAULT_MAX_CONNECTIONS,
    DEFAULT_MAX_MESSAGE_BYTES, DEFAULT_MAX_PENDING_REQUESTS, DEFAULT_MAX_PIPELINED_REQUESTS,
    DEFAULT_PORT,
};
pub use listener::{serve, Server};
