//! What the server is configured with and shares with its threads: limits,
//! the stop flag, the counters, and the per-run context.

use std::io;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Default cap on one incoming message (a 224×224 uint8 RGB image is 150 KB).
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;
/// Default cap on simultaneously open connections.
pub const DEFAULT_MAX_CONNECTIONS: usize = 64;
/// Port openpi's `serve_policy.py` uses.
pub const DEFAULT_PORT: u16 = 8000;

/// How often blocked threads look at the shutdown flag.
pub(super) const POLL: Duration = Duration::from_millis(100);

#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Interface to bind: `127.0.0.1` by default (the server drives a robot); `0.0.0.0`, openpi's
    /// default, only deliberately.
    pub host: String,
    /// Port; `0` picks a free one (see [`Server::local_addr`](crate::Server::local_addr)).
    pub port: u16,
    /// Larger incoming messages are refused with close code 1009.
    pub max_message_bytes: usize,
    /// Further connections get HTTP 503 until one closes.
    pub max_connections: usize,
    /// Time a new connection gets to send its HTTP request head.
    pub handshake_timeout: Duration,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            host: "127.0.0.1".into(),
            port: DEFAULT_PORT,
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            max_connections: DEFAULT_MAX_CONNECTIONS,
            handshake_timeout: Duration::from_secs(10),
        }
    }
}

impl ServeConfig {
    pub fn new(host: impl Into<String>, port: u16) -> Self {
        ServeConfig {
            host: host.into(),
            port,
            ..Default::default()
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot bind {addr}: {source}")]
    Bind { addr: String, source: io::Error },
    #[error("server socket error: {0}")]
    Io(#[from] io::Error),
    #[error("cannot encode server metadata: {0}")]
    Metadata(String),
    #[error("cannot install the SIGINT/SIGTERM handler: {0}")]
    Signal(String),
}

/// Cloneable stop flag. `trigger()` makes [`Server::run`](crate::Server::run) close every
/// connection (close code 1001) and return within ~100 ms plus any running inference.
#[derive(Debug, Clone, Default)]
pub struct ShutdownHandle(Arc<AtomicBool>);

impl ShutdownHandle {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn trigger(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_triggered(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
    /// Trigger on SIGINT / SIGTERM (and SIGHUP); a second signal exits the process
    /// with status 130. Process-wide: can be installed only once.
    pub fn install_signal_handler(&self) -> Result<(), ServeError> {
        let flag = self.0.clone();
        ctrlc::set_handler(move || {
            if flag.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
        })
        .map_err(|e| ServeError::Signal(e.to_string()))
    }
}

/// Counters, returned by [`Server::run`](crate::Server::run).
#[derive(Debug, Default)]
pub struct ServeStats {
    pub connections: AtomicU64,
    pub replies: AtomicU64,
    /// Connections closed with an error reason.
    pub rejected: AtomicU64,
}

pub(super) struct Ctx<'a> {
    pub(super) config: &'a ServeConfig,
    pub(super) metadata: &'a [u8],
    pub(super) shutdown: &'a ShutdownHandle,
    pub(super) stats: &'a ServeStats,
}
