//! Graceful limits: a request storm is refused past `max_pending_requests` (and a pipelining
//! client past `max_pipelined_requests`) with a one-line reason and close 1013, and a request
//! whose model call fails or panics leaves the requests queued behind it unharmed.
//!
//! Determinism comes from a gate: a request with the prompt `hold…` keeps the worker busy
//! until the test releases it, so what is queued at that moment is known.

mod common;

use common::*;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{self, Receiver, Sender};
use std::thread;
use std::time::Duration;
use tungstenite::Message;
use vla_server::fake::PROMPT_KEY;
use vla_server::{
    close_code, FakePolicy, Metadata, PolicyReply, RequestError, ServedPolicy, WireObservation,
};

/// The fake policy, except that `hold` (and `hold:fail`, `hold:panic`) signal `entered` and
/// wait for `release` first, then answer (or fail, or panic).
struct Gated {
    inner: FakePolicy,
    entered: Sender<()>,
    release: Receiver<()>,
}

impl ServedPolicy for Gated {
    fn metadata(&self) -> Metadata {
        self.inner.metadata()
    }

    fn infer(&mut self, obs: &WireObservation) -> Result<PolicyReply, RequestError> {
        let prompt = obs.string_opt(PROMPT_KEY)?.unwrap_or_default();
        if prompt.starts_with("hold") {
            let _ = self.entered.send(());
            let _ = self.release.recv_timeout(Duration::from_secs(20));
            match prompt.as_str() {
                "hold:fail" => return Err(RequestError::Internal("gated request fails".into())),
                "hold:panic" => panic!("gated request panics"),
                _ => {}
            }
        }
        self.inner.infer(obs)
    }
}

/// A server on the gated policy, with the handles that open and watch the gate.
fn start_gated(
    tweak: impl FnOnce(&mut vla_server::ServeConfig),
) -> (Running, Receiver<()>, Sender<()>) {
    let (entered_tx, entered) = mpsc::channel();
    let (release, release_rx) = mpsc::channel();
    let policy = Gated {
        inner: small_policy(),
        entered: entered_tx,
        release: release_rx,
    };
    (start(policy, tweak), entered, release)
}

/// The first action of the reply; requests here send zero images, so with an empty prompt
/// it is exactly `state[0]`, the request's id.
fn first_action(ws: &mut Client) -> f32 {
    match ws.read().expect("reply") {
        Message::Binary(b) => {
            let reply = vla_server::codec::decode(&b).expect("reply decodes");
            actions(&reply).1[0]
        }
        other => panic!("expected a binary reply, got {other:?}"),
    }
}

fn send(ws: &mut Client, id: f32, prompt: &str) {
    ws.send(Message::binary(obs(8, 8, &state(id), prompt).encode()))
        .expect("send");
}

/// Send a `hold…` request and wait until the worker runs it.
fn hold(ws: &mut Client, id: f32, prompt: &str, entered: &Receiver<()>) {
    send(ws, id, prompt);
    entered
        .recv_timeout(Duration::from_secs(10))
        .expect("worker runs the held request");
}

#[test]
fn a_storm_past_max_pending_requests_is_refused_with_the_bound_named() {
    let (srv, entered, release) = start_gated(|c| c.max_pending_requests = 3);
    let (mut held, _) = connect(srv.addr);
    hold(&mut held, 1.0, "hold", &entered);

    // Three more requests for the two places left: exactly one is refused, at once (the
    // others wait behind the held one, so the first answer to arrive is the refusal).
    let (done_tx, done) = mpsc::channel();
    let storm: Vec<_> = [2.0f32, 3.0, 4.0]
        .into_iter()
        .map(|id| {
            let (mut ws, _) = connect(srv.addr);
            send(&mut ws, id, "");
            let done_tx = done_tx.clone();
            thread::spawn(move || {
                let outcome = match ws.read().expect("an answer") {
                    Message::Binary(b) => {
                        let reply = vla_server::codec::decode(&b).expect("reply decodes");
                        Ok(actions(&reply).1[0])
                    }
                    Message::Text(reason) => {
                        let code = loop {
                            match ws.read() {
                                Ok(Message::Close(Some(f))) => break u16::from(f.code),
                                Ok(_) => continue,
                                Err(e) => panic!("expected a close frame, got {e}"),
                            }
                        };
                        Err((reason.to_string(), code))
                    }
                    other => panic!("unexpected {other:?}"),
                };
                done_tx.send((id, outcome.clone())).unwrap();
                outcome
            })
        })
        .collect();
    let (refused_id, first) = done
        .recv_timeout(Duration::from_secs(10))
        .expect("a refusal");
    let (reason, code) = first.expect_err("the first answer is the refusal");
    assert_eq!(code, close_code::TRY_AGAIN_LATER, "{reason}");
    assert!(
        reason.contains("server busy")
            && reason.contains("max_pending_requests = 3")
            && reason.contains("--max-pending-requests"),
        "{reason}"
    );
    assert!(!reason.contains('\n'));

    release.send(()).unwrap();
    assert_eq!(
        first_action(&mut held),
        1.0 + 0.004,
        "held request: its own reply"
    );
    for (t, id) in storm.into_iter().zip([2.0f32, 3.0, 4.0]) {
        let outcome = t.join().expect("client thread");
        if id != refused_id {
            assert_eq!(outcome, Ok(id), "queued request {id}: its own reply");
        }
    }
    // The places are free again: a new client is served.
    let (mut ws, _) = connect(srv.addr);
    send(&mut ws, 5.0, "");
    assert_eq!(first_action(&mut ws), 5.0);
    drop((held, ws));
    let stats = srv.stop();
    assert_eq!(stats.busy.load(Ordering::Relaxed), 1);
    assert_eq!(stats.replies.load(Ordering::Relaxed), 4);
}

#[test]
fn a_client_pipelining_past_max_pipelined_requests_is_refused() {
    let (srv, entered, release) = start_gated(|c| c.max_pipelined_requests = 2);
    let (mut ws, _) = connect(srv.addr);
    hold(&mut ws, 1.0, "hold", &entered);
    for id in [2.0, 3.0, 4.0] {
        send(&mut ws, id, "");
    }
    let (reason, code) = expect_error(&mut ws);
    assert_eq!(code, close_code::TRY_AGAIN_LATER, "{reason}");
    assert!(
        reason.contains("more than 2 requests sent ahead of their replies")
            && reason.contains("wait for each reply"),
        "{reason}"
    );
    release.send(()).unwrap();

    // Up to the bound, pipelined requests are answered in order.
    let (mut ws, _) = connect(srv.addr);
    hold(&mut ws, 10.0, "hold", &entered);
    send(&mut ws, 11.0, "");
    send(&mut ws, 12.0, "");
    release.send(()).unwrap();
    assert_eq!(first_action(&mut ws), 10.0 + 0.004);
    assert_eq!(first_action(&mut ws), 11.0);
    assert_eq!(first_action(&mut ws), 12.0);
    drop(ws);
    let stats = srv.stop();
    assert_eq!(stats.busy.load(Ordering::Relaxed), 1);
}

#[test]
fn a_failing_or_panicking_request_does_not_poison_the_ones_queued_behind_it() {
    let (srv, entered, release) = start_gated(|_| {});
    for (prompt, want) in [
        ("hold:panic", "policy panicked: gated request panics"),
        ("hold:fail", "gated request fails"),
    ] {
        let (mut failing, _) = connect(srv.addr);
        hold(&mut failing, 1.0, prompt, &entered);
        // Sent while the failing request runs (the pause lets them reach the queue), so they
        // are answered after it fails.
        let queued: Vec<_> = [2.0f32, 3.0]
            .into_iter()
            .map(|id| {
                let (mut ws, _) = connect(srv.addr);
                send(&mut ws, id, "");
                (ws, id)
            })
            .collect();
        thread::sleep(Duration::from_millis(100));
        release.send(()).unwrap();
        let (reason, code) = expect_error(&mut failing);
        assert_eq!(code, close_code::INTERNAL_ERROR, "{prompt}: {reason}");
        assert!(reason.contains(want), "{prompt}: {reason}");
        for (mut ws, id) in queued {
            assert_eq!(
                first_action(&mut ws),
                id,
                "{prompt}: request {id} queued behind it"
            );
            // and the connection goes on serving
            send(&mut ws, id + 100.0, "");
            assert_eq!(first_action(&mut ws), id + 100.0, "{prompt}: next request");
        }
        // The failed client reconnects and is served.
        let (mut again, _) = connect(srv.addr);
        send(&mut again, 7.0, "");
        assert_eq!(
            first_action(&mut again),
            7.0,
            "{prompt}: reconnected client"
        );
    }
    srv.stop();
}

#[test]
fn zero_max_pending_requests_is_a_setting_error() {
    let config = vla_server::ServeConfig {
        max_pending_requests: 0,
        ..vla_server::ServeConfig::new("127.0.0.1", 0)
    };
    let e = vla_server::Server::bind(config).err().expect("refused");
    assert!(e.to_string().contains("max_pending_requests is 0"), "{e}");
}
