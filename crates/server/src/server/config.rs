//! What the server is configured with and shares with its threads: limits,
//! the stop flag, the counters, and the per-run context.

use std::io;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Default cap on one incoming message (a 224×224 uint8 RGB image is 150 KB).
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;
/// Default cap on simultaneously open connections.
pub const DEFAULT_MAX_CONNECTIONS: usize = 64;
/// Default cap on requests handed to the model and not yet answered (the running one
/// included). Inference is serialised, so the last of 16 waits for 15 others: at 100 ms each,
/// 1.5 s, by which time its observation is stale for a robot.
pub const DEFAULT_MAX_PENDING_REQUESTS: usize = 16;
/// Default cap on requests one connection sends ahead of its replies (openpi's client sends
/// none: it waits for each reply).
pub const DEFAULT_MAX_PIPELINED_REQUESTS: usize = 4;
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
    /// Requests handed to the model and not yet answered, the running one included; one more
    /// is refused with a text reason and close code 1013 (try again later) instead of queueing
    /// without limit. At least 1.
    pub max_pending_requests: usize,
    /// Requests a connection may send while its previous one is still being answered; one more
    /// closes it with 1013. Frames past the limit are not buffered.
    pub max_pipelined_requests: usize,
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
            max_pending_requests: DEFAULT_MAX_PENDING_REQUESTS,
            max_pipelined_requests: DEFAULT_MAX_PIPELINED_REQUESTS,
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

    /// Settings no server can run with (checked by [`Server::bind`](crate::Server::bind);
    /// callers that load a model first can check before).
    pub fn validate(&self) -> Result<(), ServeError> {
        if self.max_pending_requests == 0 {
            return Err(ServeError::Config(
                "max_pending_requests is 0, so every request would be refused; use at least 1 \
                 (the running request counts)"
                    .into(),
            ));
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("invalid server setting: {0}")]
    Config(String),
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
    /// Of those, requests refused by `max_pending_requests` or `max_pipelined_requests`.
    pub busy: AtomicU64,
}

pub(super) struct Ctx<'a> {
    pub(super) config: &'a ServeConfig,
    pub(super) metadata: &'a [u8],
    pub(super) shutdown: &'a ShutdownHandle,
    pub(super) stats: &'a ServeStats,
    pub(super) queue: &'a Queue,
}

/// The count of requests handed to the worker and not yet answered, against its bound.
pub(super) struct Queue {
    depth: AtomicUsize,
    limit: usize,
}

/// One reserved place in the queue; dropping it frees the place.
pub(super) struct Slot<'a>(&'a AtomicUsize);

impl Queue {
    pub(super) fn new(limit: usize) -> Self {
        Queue {
            depth: AtomicUsize::new(0),
            limit,
        }
    }

    pub(super) fn limit(&self) -> usize {
        self.limit
    }

    /// A place, or `None` when `limit` requests are already waiting or running.
    pub(super) fn try_reserve(&self) -> Option<Slot<'_>> {
        self.depth
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < self.limit).then_some(n + 1)
            })
            .ok()
            .map(|_| Slot(&self.depth))
    }
}

impl Drop for Slot<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}
