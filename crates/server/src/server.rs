//! The blocking server: one accept loop, one thread per connection, one
//! inference worker that owns the policy (FIFO queue, so concurrent clients
//! are served in turn, never concurrently).

use crate::codec;
use crate::health::{self, Head, PrefixedStream};
use crate::observation::WireObservation;
use crate::protocol::{
    close_code, encode_reply, PolicyReply, RequestError, ServedPolicy, ServerTiming,
};
use std::collections::VecDeque;
use std::io::{self, Read};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};
use tungstenite::error::{CapacityError, ProtocolError};
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::protocol::{CloseFrame, WebSocketConfig};
use tungstenite::{Message, WebSocket};

/// Default cap on one incoming message (a 224×224 uint8 RGB image is 150 KB).
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;
/// Default cap on simultaneously open connections.
pub const DEFAULT_MAX_CONNECTIONS: usize = 64;
/// Port openpi's `serve_policy.py` uses.
pub const DEFAULT_PORT: u16 = 8000;

/// How often blocked threads look at the shutdown flag.
const POLL: Duration = Duration::from_millis(100);

#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Interface to bind: `127.0.0.1` by default (the server drives a robot); `0.0.0.0`, openpi's
    /// default, only deliberately.
    pub host: String,
    /// Port; `0` picks a free one (see [`Server::local_addr`]).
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

/// Cloneable stop flag. `trigger()` makes [`Server::run`] close every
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

/// Counters, returned by [`Server::run`].
#[derive(Debug, Default)]
pub struct ServeStats {
    pub connections: AtomicU64,
    pub replies: AtomicU64,
    /// Connections closed with an error reason.
    pub rejected: AtomicU64,
}

/// A bound server; bind first to learn the port when `port == 0`.
pub struct Server {
    listener: TcpListener,
    local_addr: SocketAddr,
    config: ServeConfig,
}

struct Job {
    obs: WireObservation,
    enqueued: Instant,
    reply: mpsc::Sender<Result<(PolicyReply, ServerTiming), RequestError>>,
}

struct Ctx<'a> {
    config: &'a ServeConfig,
    metadata: &'a [u8],
    shutdown: &'a ShutdownHandle,
    stats: &'a ServeStats,
}

/// Bind and serve until `shutdown` is triggered. Blocking.
pub fn serve<P: ServedPolicy>(
    policy: P,
    config: ServeConfig,
    shutdown: ShutdownHandle,
) -> Result<ServeStats, ServeError> {
    Server::bind(config)?.run(policy, &shutdown)
}

impl Server {
    pub fn bind(config: ServeConfig) -> Result<Server, ServeError> {
        let addr = format!("{}:{}", config.host, config.port);
        let bind_err = |source| ServeError::Bind {
            addr: addr.clone(),
            source,
        };
        let addrs: Vec<SocketAddr> = addr.to_socket_addrs().map_err(bind_err)?.collect();
        let listener = TcpListener::bind(&addrs[..]).map_err(bind_err)?;
        let local_addr = listener.local_addr()?;
        Ok(Server {
            listener,
            local_addr,
            config,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Serve until `shutdown` is triggered; returns after every connection
    /// thread and the worker have finished.
    pub fn run<P: ServedPolicy>(
        self,
        mut policy: P,
        shutdown: &ShutdownHandle,
    ) -> Result<ServeStats, ServeError> {
        let metadata = codec::encode(&policy.metadata().to_value())
            .map_err(|e| ServeError::Metadata(e.to_string()))?;
        self.listener.set_nonblocking(true)?;
        let stats = ServeStats::default();
        let active = AtomicUsize::new(0);
        let ctx = Ctx {
            config: &self.config,
            metadata: &metadata,
            shutdown,
            stats: &stats,
        };
        log::info!("vla-server listening on ws://{}", self.local_addr);

        thread::scope(|scope| {
            let (jobs_tx, jobs_rx) = mpsc::channel::<Job>();
            let policy = &mut policy;
            thread::Builder::new()
                .name("vla-infer".into())
                .spawn_scoped(scope, move || worker(policy, jobs_rx, shutdown))?;

            while !shutdown.is_triggered() {
                let (mut stream, peer) = match self.listener.accept() {
                    Ok(c) => c,
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                        thread::sleep(Duration::from_millis(10));
                        continue;
                    }
                    Err(e) => {
                        // e.g. EMFILE: back off instead of spinning
                        log::warn!("accept failed: {e}");
                        thread::sleep(POLL);
                        continue;
                    }
                };
                if stream.set_nonblocking(false).is_err() {
                    continue;
                }
                if active.load(Ordering::SeqCst) >= self.config.max_connections {
                    log::warn!(
                        "refusing {peer}: {} connections open",
                        self.config.max_connections
                    );
                    health::respond(
                        &mut stream,
                        "503 Service Unavailable",
                        "too many connections\n",
                    );
                    continue;
                }
                active.fetch_add(1, Ordering::SeqCst);
                let jobs = jobs_tx.clone();
                let (ctx, active) = (&ctx, &active);
                let spawned = thread::Builder::new()
                    .name(format!("vla-conn-{peer}"))
                    .spawn_scoped(scope, move || {
                        handle_connection(stream, peer, ctx, &jobs);
                        active.fetch_sub(1, Ordering::SeqCst);
                    });
                if let Err(e) = spawned {
                    log::warn!("cannot spawn a thread for {peer}: {e}");
                    active.fetch_sub(1, Ordering::SeqCst);
                }
            }
            log::info!("vla-server shutting down");
            Ok::<(), ServeError>(())
        })?;
        Ok(stats)
    }
}

fn worker<P: ServedPolicy>(policy: &mut P, jobs: mpsc::Receiver<Job>, shutdown: &ShutdownHandle) {
    for job in jobs {
        if shutdown.is_triggered() {
            let _ = job.reply.send(Err(RequestError::Internal(
                "server is shutting down".into(),
            )));
            continue;
        }
        let queue_ms = job.enqueued.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| policy.infer(&job.obs)));
        let infer_ms = t.elapsed().as_secs_f64() * 1e3;
        let result = match result {
            Ok(r) => r,
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                log::error!("policy panicked: {msg}");
                Err(RequestError::Internal(format!("policy panicked: {msg}")))
            }
        };
        let result = result.and_then(|r| r.validate().map(|_| r));
        let timing = ServerTiming {
            infer_ms,
            queue_ms,
            prev_total_ms: None,
        };
        let _ = job.reply.send(result.map(|r| (r, timing)));
    }
}

fn is_timeout(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io) if matches!(io.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut))
}

/// Make a reason a single line of bounded length.
fn one_line(reason: &str) -> String {
    let mut s: String = reason.split_whitespace().collect::<Vec<_>>().join(" ");
    if s.len() > 1000 {
        let mut cut = 1000;
        while !s.is_char_boundary(cut) {
            cut -= 1;
        }
        s.truncate(cut);
        s.push('…');
    }
    s
}

type Ws = WebSocket<PrefixedStream>;

enum Step {
    Continue,
    Stop,
}

fn handle_connection(mut stream: TcpStream, peer: SocketAddr, ctx: &Ctx, jobs: &mpsc::Sender<Job>) {
    let _ = stream.set_nodelay(true);
    let _ = stream.set_read_timeout(Some(ctx.config.handshake_timeout));
    let _ = stream.set_write_timeout(Some(Duration::from_secs(30)));
    let head = match health::read_head(&mut stream) {
        Ok(Head::Complete(h)) => h,
        Ok(Head::TooLarge) => {
            health::respond(
                &mut stream,
                "431 Request Header Fields Too Large",
                "request head too large\n",
            );
            return;
        }
        Ok(Head::Incomplete) | Err(_) => return,
    };
    if health::is_health_check(&head) {
        health::respond(&mut stream, "200 OK", "OK\n");
        return;
    }
    if !health::is_websocket_upgrade(&head) {
        health::respond(
            &mut stream,
            "426 Upgrade Required",
            "this is an openpi websocket policy server; GET /healthz for health\n",
        );
        return;
    }
    let mut wsconf = WebSocketConfig::default();
    wsconf.max_message_size = Some(ctx.config.max_message_bytes);
    wsconf.max_frame_size = Some(ctx.config.max_message_bytes);
    wsconf.write_buffer_size = 0;
    let mut ws =
        match tungstenite::accept_with_config(PrefixedStream::new(head, stream), Some(wsconf)) {
            Ok(ws) => ws,
            Err(e) => {
                log::debug!("{peer}: websocket handshake failed: {e}");
                return;
            }
        };
    ctx.stats.connections.fetch_add(1, Ordering::Relaxed);
    log::info!("{peer}: connected");
    let _ = ws.get_ref().inner.set_read_timeout(Some(POLL));
    if ws.send(Message::binary(ctx.metadata.to_vec())).is_err() {
        return;
    }

    let mut conn = Conn {
        ws,
        peer,
        prev_total_ms: None,
        pending: VecDeque::new(),
        peer_closed: false,
    };
    loop {
        if ctx.shutdown.is_triggered() {
            conn.close(close_code::GOING_AWAY, "server shutting down", false);
            break;
        }
        let msg = match conn.pending.pop_front() {
            Some(m) => Ok(m),
            None => conn.ws.read(),
        };
        let step = match msg {
            Ok(Message::Binary(bytes)) => conn.request(&bytes, ctx, jobs),
            Ok(Message::Text(_)) => conn.fail(
                ctx,
                close_code::UNSUPPORTED_DATA,
                "expected a binary msgpack frame, got a text frame",
                false,
            ),
            Ok(Message::Close(_)) => {
                // tungstenite queued the close reply; flush it and finish.
                let _ = conn.ws.flush();
                Step::Stop
            }
            Ok(_) => Step::Continue, // ping/pong: tungstenite answers pings itself
            Err(e) if is_timeout(&e) => Step::Continue,
            Err(tungstenite::Error::Capacity(e)) => {
                let reason = match e {
                    CapacityError::MessageTooLong { size, max_size } => {
                        format!("message of {size} bytes exceeds the server limit of {max_size} bytes (max_message_bytes)")
                    }
                    other => format!("message refused: {other}"),
                };
                conn.fail(ctx, close_code::MESSAGE_TOO_BIG, &reason, true)
            }
            Err(tungstenite::Error::Protocol(ProtocolError::ResetWithoutClosingHandshake)) => {
                // the usual way a Python client goes away: process exit, no close frame
                Step::Stop
            }
            Err(tungstenite::Error::Protocol(e)) => conn.fail(
                ctx,
                close_code::PROTOCOL_ERROR,
                &format!("websocket protocol error: {e}"),
                false,
            ),
            Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                Step::Stop
            }
            Err(e) => {
                log::info!("{peer}: connection error: {e}");
                Step::Stop
            }
        };
        if let Step::Stop = step {
            break;
        }
    }
    log::info!("{peer}: closed");
}

struct Conn {
    ws: Ws,
    peer: SocketAddr,
    prev_total_ms: Option<f64>,
    /// Frames that arrived while we were waiting for inference (pipelining client).
    pending: VecDeque<Message>,
    peer_closed: bool,
}

impl Conn {
    fn request(&mut self, bytes: &[u8], ctx: &Ctx, jobs: &mpsc::Sender<Job>) -> Step {
        let start = Instant::now();
        let obs = match WireObservation::decode(bytes) {
            Ok(o) => o,
            Err(e) => return self.fail(ctx, close_code::INVALID_PAYLOAD, &e.to_string(), false),
        };
        let (tx, rx) = mpsc::channel();
        if jobs
            .send(Job {
                obs,
                enqueued: Instant::now(),
                reply: tx,
            })
            .is_err()
        {
            return self.fail(
                ctx,
                close_code::INTERNAL_ERROR,
                "inference worker is gone",
                false,
            );
        }
        let result = loop {
            match rx.recv_timeout(Duration::from_secs(1)) {
                Ok(r) => break r,
                Err(RecvTimeoutError::Disconnected) => {
                    break Err(RequestError::Internal("inference worker is gone".into()))
                }
                Err(RecvTimeoutError::Timeout) => self.service_while_waiting(),
            }
        };
        if self.peer_closed {
            return Step::Stop;
        }
        match result.and_then(|(reply, mut timing)| {
            timing.prev_total_ms = self.prev_total_ms;
            encode_reply(&reply, &timing)
        }) {
            Ok(frame) => {
                if let Err(e) = self.ws.send(Message::binary(frame)) {
                    log::info!("{}: cannot send reply: {e}", self.peer);
                    return Step::Stop;
                }
                ctx.stats.replies.fetch_add(1, Ordering::Relaxed);
                self.prev_total_ms = Some(start.elapsed().as_secs_f64() * 1e3);
                Step::Continue
            }
            Err(e) => self.fail(ctx, e.close_code(), &e.to_string(), false),
        }
    }

    /// While a long inference (or a long queue) runs, keep answering pings so the
    /// client's keepalive (websockets: 20 s ping interval / 20 s timeout) does not fire.
    fn service_while_waiting(&mut self) {
        if self.peer_closed {
            return;
        }
        let _ = self
            .ws
            .get_ref()
            .inner
            .set_read_timeout(Some(Duration::from_millis(10)));
        match self.ws.read() {
            Ok(Message::Close(_)) => {
                let _ = self.ws.flush();
                self.peer_closed = true;
            }
            Ok(m @ (Message::Binary(_) | Message::Text(_))) => self.pending.push_back(m),
            Ok(_) => {}
            Err(e) if is_timeout(&e) => {}
            Err(_) => self.peer_closed = true,
        }
        let _ = self.ws.get_ref().inner.set_read_timeout(Some(POLL));
    }

    fn fail(&mut self, ctx: &Ctx, code: u16, reason: &str, oversize: bool) -> Step {
        ctx.stats.rejected.fetch_add(1, Ordering::Relaxed);
        log::warn!("{}: closing with {code}: {reason}", self.peer);
        self.close(code, reason, oversize);
        Step::Stop
    }

    /// Send the reason as a text frame (what openpi clients raise on), then a close
    /// frame, then wait briefly for the peer's close so the reason is not lost to a reset.
    fn close(&mut self, code: u16, reason: &str, oversize: bool) {
        let line = one_line(reason);
        if code != close_code::GOING_AWAY {
            let _ = self.ws.send(Message::text(line.clone()));
        }
        let mut short = line;
        if short.len() > 120 {
            let mut cut = 120;
            while !short.is_char_boundary(cut) {
                cut -= 1;
            }
            short.truncate(cut);
        }
        let _ = self.ws.close(Some(CloseFrame {
            code: CloseCode::from(code),
            reason: short.into(),
        }));
        let deadline = Instant::now() + Duration::from_secs(1);
        if oversize {
            // The rest of the oversize frame is still arriving; discard it raw
            // (tungstenite would try to buffer it).
            let mut sink = vec![0u8; 64 * 1024];
            while Instant::now() < deadline {
                match self.ws.get_mut().inner.read(&mut sink) {
                    Ok(0) => break,
                    Ok(_) => {}
                    Err(e)
                        if matches!(
                            e.kind(),
                            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                        ) => {}
                    Err(_) => break,
                }
            }
        } else {
            while Instant::now() < deadline {
                match self.ws.read() {
                    Ok(_) => {}
                    Err(e) if is_timeout(&e) => {}
                    Err(_) => break,
                }
            }
        }
        let _ = self.ws.get_ref().inner.shutdown(std::net::Shutdown::Both);
    }
}

#[cfg(test)]
mod tests {
    use super::one_line;

    #[test]
    fn reasons_become_one_line() {
        assert_eq!(one_line("a\nb\r\n  c"), "a b c");
        let long = "é".repeat(800);
        let s = one_line(&long);
        assert!(s.len() <= 1003 && s.ends_with('…'));
    }
}
