//! One websocket connection: the HTTP head (health checks, upgrade), then
//! requests handed to the worker, and closing with a reason.

use crate::health::{self, Head, PrefixedStream};
use crate::observation::WireObservation;
use crate::protocol::{close_code, encode_reply, RequestError};
use crate::server::config::{Ctx, POLL};
use crate::server::worker::Job;
use std::collections::VecDeque;
use std::io::{self, Read};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};
use tungstenite::error::{CapacityError, ProtocolError};
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::protocol::{CloseFrame, WebSocketConfig};
use tungstenite::{Message, WebSocket};
use vla_text::one_line;

fn is_timeout(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io) if matches!(io.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut))
}

type Ws = WebSocket<PrefixedStream>;

enum Step {
    Continue,
    Stop,
}

pub(super) fn handle_connection<'q>(
    mut stream: TcpStream,
    peer: SocketAddr,
    ctx: &Ctx<'q>,
    jobs: &mpsc::Sender<Job<'q>>,
) {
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
        pipelined_too_many: false,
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
    /// Frames that arrived while we were waiting for inference (pipelining client), at most
    /// `max_pipelined_requests`.
    pending: VecDeque<Message>,
    peer_closed: bool,
    /// One more frame than `max_pipelined_requests` arrived.
    pipelined_too_many: bool,
}

impl Conn {
    fn request<'q>(&mut self, bytes: &[u8], ctx: &Ctx<'q>, jobs: &mpsc::Sender<Job<'q>>) -> Step {
        let start = Instant::now();
        let obs = match WireObservation::decode(bytes) {
            Ok(o) => o,
            Err(e) => return self.fail(ctx, close_code::INVALID_PAYLOAD, &e.to_string(), false),
        };
        let Some(slot) = ctx.queue.try_reserve() else {
            let n = ctx.queue.limit();
            return self.busy(
                ctx,
                &format!(
                    "server busy: {n} requests are already waiting for or running on the model \
                     (max_pending_requests = {n}); send again after a reply or a short wait, \
                     or start the server with a larger --max-pending-requests"
                ),
            );
        };
        let (tx, rx) = mpsc::channel();
        if jobs
            .send(Job {
                obs,
                enqueued: Instant::now(),
                reply: tx,
                slot,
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
                Err(RecvTimeoutError::Timeout) => {
                    self.service_while_waiting(ctx.config.max_pipelined_requests);
                    if self.pipelined_too_many {
                        let n = ctx.config.max_pipelined_requests;
                        return self.busy(
                            ctx,
                            &format!(
                                "more than {n} requests sent ahead of their replies \
                                 (max_pipelined_requests = {n}); wait for each reply before \
                                 sending the next"
                            ),
                        );
                    }
                }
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
    /// client's keepalive (websockets: 20 s ping interval / 20 s timeout) does not fire, and
    /// keep up to `max_pipelined` requests sent meanwhile.
    fn service_while_waiting(&mut self, max_pipelined: usize) {
        if self.peer_closed || self.pipelined_too_many {
            return;
        }
        let _ = self
            .ws
            .get_ref()
            .inner
            .set_read_timeout(Some(Duration::from_millis(10)));
        // Bounded, so a peer flooding pings cannot keep its own reply waiting.
        for _ in 0..64 {
            match self.ws.read() {
                Ok(Message::Close(_)) => {
                    let _ = self.ws.flush();
                    self.peer_closed = true;
                }
                Ok(m @ (Message::Binary(_) | Message::Text(_))) => {
                    if self.pending.len() < max_pipelined {
                        self.pending.push_back(m);
                        continue;
                    }
                    self.pipelined_too_many = true;
                }
                Ok(_) => continue,
                Err(e) if is_timeout(&e) => {}
                Err(_) => self.peer_closed = true,
            }
            break;
        }
        let _ = self.ws.get_ref().inner.set_read_timeout(Some(POLL));
    }

    /// Refuse a request the bounds leave no room for (see `ServeConfig::max_pending_requests`).
    fn busy(&mut self, ctx: &Ctx, reason: &str) -> Step {
        ctx.stats.busy.fetch_add(1, Ordering::Relaxed);
        self.fail(ctx, close_code::TRY_AGAIN_LATER, reason, false)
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
    use vla_text::one_line;

    #[test]
    fn reasons_become_one_line() {
        assert_eq!(one_line("a\nb\r\n  c"), "a b c");
        let long = "é".repeat(800);
        let s = one_line(&long);
        assert!(s.len() <= 1003 && s.ends_with('…'));
    }
}
