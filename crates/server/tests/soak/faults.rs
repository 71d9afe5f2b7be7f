//! The faults a hostile or broken peer injects, each with what the server must do about it.
//! A fault's `Err` is a server misbehaviour (a lost or crossed reply, a missing reason, a wrong
//! close code); what only needs surviving (a dropped socket) returns `Ok` and is judged by
//! the other clients and the final checks.

use std::io::{Read, Write};
use std::net::Shutdown;
use std::time::Duration;

use tungstenite::Message;
use vla_server::close_code;

use super::client::{
    connect, raw_frame, read_answer, read_refusal, request, round_trip, tcp, write_raw, Request, Ws,
};
use super::rng::Rng;
use super::shared::Shared;

#[derive(Debug, Clone, Copy)]
pub enum Fault {
    /// A frame header announcing more bytes than follow, then the socket dropped.
    DropMidFrame,
    /// A well-formed request written in pieces with pauses between them; its reply checked.
    HalfWrittenThenFinished,
    /// Up to three requests sent at once, the replies read late; each checked, in order.
    SlowReader,
    /// A frame over `max_message_bytes`: reason and close 1009.
    Oversized,
    /// A request cut short: reason and close 1007.
    Truncated,
    /// Bytes that are no msgpack at all: reason and close 1007.
    Malformed,
    /// A request with a few bytes changed: a reply or a reason, never silence.
    Mutated,
    /// A text frame: reason and close 1003.
    TextFrame,
    /// An unmasked client frame (RFC 6455 forbids it): reason and close 1002.
    Unmasked,
    /// Requests sent, the metadata and every reply never read, the socket held, then dropped.
    NeverReads,
    /// A request sent and the socket dropped before the reply.
    DropBeforeReply,
    /// Half an HTTP request head, a pause, the socket dropped.
    PartialHead,
    /// Junk instead of an HTTP request: an HTTP 4xx.
    NotHttp,
    /// `GET /healthz` between the others: 200.
    Healthz,
}

pub const ALL: [Fault; 14] = [
    Fault::DropMidFrame,
    Fault::HalfWrittenThenFinished,
    Fault::SlowReader,
    Fault::Oversized,
    Fault::Truncated,
    Fault::Malformed,
    Fault::Mutated,
    Fault::TextFrame,
    Fault::Unmasked,
    Fault::NeverReads,
    Fault::DropBeforeReply,
    Fault::PartialHead,
    Fault::NotHttp,
    Fault::Healthz,
];

impl Fault {
    pub fn name(self) -> &'static str {
        match self {
            Fault::DropMidFrame => "dropped mid-frame",
            Fault::HalfWrittenThenFinished => "half-written, then finished",
            Fault::SlowReader => "slow reader",
            Fault::Oversized => "oversized frame",
            Fault::Truncated => "truncated msgpack",
            Fault::Malformed => "malformed msgpack",
            Fault::Mutated => "mutated request",
            Fault::TextFrame => "text frame",
            Fault::Unmasked => "unmasked frame",
            Fault::NeverReads => "never reads",
            Fault::DropBeforeReply => "dropped before the reply",
            Fault::PartialHead => "partial HTTP head",
            Fault::NotHttp => "not HTTP",
            Fault::Healthz => "healthz",
        }
    }
}

fn pause(rng: &mut Rng, max_ms: usize) {
    std::thread::sleep(Duration::from_millis(rng.below(max_ms + 1) as u64));
}

fn mask(rng: &mut Rng) -> [u8; 4] {
    (rng.next_u64() as u32).to_le_bytes()
}

/// The error form with this close code, its reason containing `want`.
fn expect_refusal(ws: &mut Ws, code: u16, want: &str) -> Result<(), String> {
    let (reason, got) = read_refusal(ws)?;
    if got != code || !reason.contains(want) {
        return Err(format!(
            "want close {code} with a reason containing {want:?}, got {got}: {reason:?}"
        ));
    }
    Ok(())
}

/// `frame` on a new connection must get the error form with `code` and a reason holding `want`.
fn refused(
    addr: std::net::SocketAddr,
    frame: Message,
    code: u16,
    want: &str,
) -> Result<(), String> {
    let mut ws = connect(addr, true)?;
    ws.send(frame).map_err(|e| format!("send: {e}"))?;
    expect_refusal(&mut ws, code, want)
}

/// Run one fault as client `client`; `seq` numbers its well-formed requests.
pub fn inject(
    fault: Fault,
    shared: &Shared,
    rng: &mut Rng,
    client: usize,
    seq: &mut u64,
) -> Result<(), String> {
    let mut next = |rng: &mut Rng| -> Request {
        *seq += 1;
        request(&shared.policy, client, *seq, rng)
    };
    let addr = shared.addr;
    match fault {
        Fault::DropMidFrame => {
            let mut ws = connect(addr, true)?;
            let req = next(rng);
            let frame = raw_frame(0x2, &req.bytes, Some(mask(rng)));
            let cut = 2 + rng.below(frame.len() - 3);
            write_raw(&mut ws, &frame[..cut])?;
        }
        Fault::HalfWrittenThenFinished => {
            let mut ws = connect(addr, true)?;
            let req = next(rng);
            let frame = raw_frame(0x2, &req.bytes, Some(mask(rng)));
            shared.count_request();
            let pieces = 2 + rng.below(4);
            let mut at = 0;
            for i in 1..=pieces {
                let end = if i == pieces {
                    frame.len()
                } else {
                    (at + 1 + rng.below(frame.len() / pieces)).min(frame.len() - 1)
                };
                write_raw(&mut ws, &frame[at..end])?;
                at = end;
                pause(rng, 30);
            }
            let bytes = read_answer(&mut ws).map_err(|e| format!("{}: {e}", req.what))?;
            super::client::check_reply(&bytes, &req)?;
            shared.count_reply(None);
        }
        Fault::SlowReader => {
            let mut ws = connect(addr, true)?;
            let reqs: Vec<Request> = (0..1 + rng.below(3)).map(|_| next(rng)).collect();
            for req in &reqs {
                shared.count_request();
                ws.send(Message::binary(req.bytes.clone()))
                    .map_err(|e| format!("{}: send: {e}", req.what))?;
            }
            pause(rng, 300);
            for req in &reqs {
                let bytes = read_answer(&mut ws).map_err(|e| format!("{}: {e}", req.what))?;
                super::client::check_reply(&bytes, req)?;
                shared.count_reply(None);
            }
            // and the connection serves on
            let req = next(rng);
            round_trip(shared, &mut ws, &req)?;
        }
        Fault::Oversized => {
            let n = shared.max_message_bytes + 1 + rng.below(shared.max_message_bytes / 2);
            let frame = Message::binary(vec![0x80; n]);
            refused(
                addr,
                frame,
                close_code::MESSAGE_TOO_BIG,
                "exceeds the server limit",
            )?;
        }
        Fault::Truncated => {
            let req = next(rng);
            let cut = 1 + rng.below(req.bytes.len() - 1);
            let frame = Message::binary(req.bytes[..cut].to_vec());
            refused(addr, frame, close_code::INVALID_PAYLOAD, "msgpack")?;
        }
        Fault::Malformed => {
            // 0xc1 is the one byte msgpack never uses
            let mut junk = vec![0xc1];
            junk.extend((0..rng.below(64)).map(|_| rng.next_u64() as u8));
            let frame = Message::binary(junk);
            refused(
                addr,
                frame,
                close_code::INVALID_PAYLOAD,
                "invalid msgpack at byte 0",
            )?;
        }
        Fault::Mutated => {
            let mut ws = connect(addr, true)?;
            let mut bytes = next(rng).bytes;
            for _ in 0..1 + rng.below(8) {
                let i = rng.below(bytes.len());
                bytes[i] = rng.next_u64() as u8;
            }
            ws.send(Message::binary(bytes))
                .map_err(|e| format!("send: {e}"))?;
            match read_answer(&mut ws) {
                Ok(_) => {}
                Err(e) if e.starts_with("refused: ") => {}
                Err(e) => return Err(format!("neither a reply nor a reason: {e}")),
            }
        }
        Fault::TextFrame => {
            let frame = Message::text("{\"observation\": 1}");
            refused(
                addr,
                frame,
                close_code::UNSUPPORTED_DATA,
                "expected a binary msgpack frame",
            )?;
        }
        Fault::Unmasked => {
            let mut ws = connect(addr, true)?;
            let req = next(rng);
            write_raw(&mut ws, &raw_frame(0x2, &req.bytes, None))?;
            expect_refusal(
                &mut ws,
                close_code::PROTOCOL_ERROR,
                "websocket protocol error",
            )?;
        }
        Fault::NeverReads => {
            let mut ws = connect(addr, false)?;
            for _ in 0..1 + rng.below(8) {
                let req = next(rng);
                if ws.send(Message::binary(req.bytes)).is_err() {
                    break; // refused for pipelining too much, unread
                }
            }
            pause(rng, 300);
        }
        Fault::DropBeforeReply => {
            let mut ws = connect(addr, true)?;
            let req = next(rng);
            ws.send(Message::binary(req.bytes))
                .map_err(|e| format!("send: {e}"))?;
        }
        Fault::PartialHead => {
            let mut s = tcp(addr)?;
            let head = b"GET / HTTP/1.1\r\nHost: soak\r\nUpgrade: websocket\r\n";
            let _ = s.write_all(&head[..1 + rng.below(head.len() - 1)]);
            pause(rng, 200);
        }
        Fault::NotHttp => {
            let mut s = tcp(addr)?;
            let mut junk: Vec<u8> = (0..1 + rng.below(256))
                .map(|_| b' ' + (rng.next_u64() % 95) as u8)
                .collect();
            junk.extend_from_slice(b"\r\n\r\n");
            s.write_all(&junk).map_err(|e| format!("write: {e}"))?;
            let mut answer = String::new();
            let _ = s.read_to_string(&mut answer);
            if !answer.starts_with("HTTP/1.1 4") {
                return Err(format!("junk head: want an HTTP 4xx, got {answer:?}"));
            }
        }
        Fault::Healthz => healthz(addr)?,
    }
    Ok(())
}

pub fn healthz(addr: std::net::SocketAddr) -> Result<(), String> {
    let mut s = tcp(addr)?;
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: soak\r\n\r\n")
        .map_err(|e| format!("write: {e}"))?;
    let _ = s.shutdown(Shutdown::Write);
    let mut answer = String::new();
    let _ = s.read_to_string(&mut answer);
    if !answer.starts_with("HTTP/1.1 200 OK") {
        return Err(format!("healthz: want 200, got {answer:?}"));
    }
    Ok(())
}

/// A faulty client until the end: one fault after another, picked at random.
pub fn faulty(shared: &Shared, client: usize) {
    let mut rng = Rng::new(shared.seed ^ 0xfa17 ^ ((client as u64) << 32));
    let mut seq = 0u64;
    while !shared.finished() {
        let fault = *rng.pick(&ALL);
        shared.count_fault(fault.name());
        if let Err(e) = inject(fault, shared, &mut rng, client, &mut seq) {
            shared.fail(format!("client {client}, {}: {e}", fault.name()));
        }
    }
}
