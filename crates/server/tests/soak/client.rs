//! The soak's client side: connecting, well-formed requests whose replies can be checked
//! exactly (the fake policy echoes the state and the prompt's length), raw frames for the
//! faults, and the well-behaved client loop.

use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use tungstenite::{Message, WebSocket};
use vla_server::fake::{IMAGE_KEY, PROMPT_KEY, STATE_KEY};
use vla_server::{FakePolicy, NdArray, WireObservation};

use super::rng::Rng;
use super::shared::Shared;

/// How long a client waits for any answer before calling the request lost.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(10);

pub type Ws = WebSocket<TcpStream>;

pub fn tcp(addr: SocketAddr) -> Result<TcpStream, String> {
    let s = TcpStream::connect_timeout(&addr, Duration::from_secs(5))
        .map_err(|e| format!("tcp connect: {e}"))?;
    let _ = s.set_nodelay(true);
    let _ = s.set_read_timeout(Some(ANSWER_TIMEOUT));
    let _ = s.set_write_timeout(Some(ANSWER_TIMEOUT));
    Ok(s)
}

/// Handshake, and the metadata frame unless `read_metadata` is false (a client that never
/// reads).
pub fn connect(addr: SocketAddr, read_metadata: bool) -> Result<Ws, String> {
    let (mut ws, _) = tungstenite::client(format!("ws://{addr}/"), tcp(addr)?)
        .map_err(|e| format!("websocket handshake: {e}"))?;
    if read_metadata {
        match ws.read() {
            Ok(Message::Binary(_)) => {}
            other => return Err(format!("expected the metadata frame, got {other:?}")),
        }
    }
    Ok(ws)
}

/// A well-formed request and the exact chunk the fake policy must answer it with.
pub struct Request {
    pub bytes: Vec<u8>,
    pub want: Vec<f32>,
    pub what: String,
}

/// Request `seq` of `client`: the state carries both numbers and random values, the prompt
/// both numbers again, so no other request's reply can pass for this one's.
pub fn request(policy: &FakePolicy, client: usize, seq: u64, rng: &mut Rng) -> Request {
    let mut state = vec![0f32; policy.state_dim];
    state[0] = client as f32;
    state[1] = (seq % (1 << 24)) as f32;
    for v in &mut state[2..] {
        *v = (rng.below(2001) as f32 - 1000.0) / 1000.0;
    }
    let prompt = format!("c{client} r{seq}");
    let (h, w) = policy.image_size;
    let obs = WireObservation::new()
        .with(
            IMAGE_KEY,
            NdArray::from_u8(vec![h, w, 3], vec![0; h * w * 3]).expect("image"),
        )
        .with(
            STATE_KEY,
            NdArray::from_f32(vec![state.len()], &state).expect("state"),
        )
        .with(PROMPT_KEY, prompt.as_str());
    Request {
        bytes: obs.encode(),
        // a zero image has mean 0
        want: policy.expected_actions(&state, 0.0, prompt.chars().count()),
        what: format!("client {client} request {seq}"),
    }
}

/// The next data frame: `Ok(binary)`, or `Err` naming the refusal (text reason), the close,
/// the timeout or the IO error.
pub fn read_answer(ws: &mut Ws) -> Result<Vec<u8>, String> {
    loop {
        match ws.read() {
            Ok(Message::Binary(b)) => return Ok(b.to_vec()),
            Ok(Message::Text(t)) => return Err(format!("refused: {t}")),
            Ok(Message::Close(f)) => return Err(format!("closed: {f:?}")),
            Ok(_) => continue,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Err(format!("lost: no answer within {ANSWER_TIMEOUT:?}"))
            }
            Err(e) => return Err(format!("connection error: {e}")),
        }
    }
}

/// Exactly this request's chunk, bit for bit.
pub fn check_reply(bytes: &[u8], req: &Request) -> Result<(), String> {
    let reply = vla_server::codec::decode(bytes).map_err(|e| format!("undecodable reply: {e}"))?;
    let got = match reply.get("actions") {
        Some(vla_server::Value::NdArray(a)) => a
            .to_f32_vec()
            .ok_or_else(|| format!("actions not f32: {}", a.dtype))?,
        other => return Err(format!("reply without actions: {other:?}")),
    };
    let same = got.len() == req.want.len()
        && got
            .iter()
            .zip(&req.want)
            .all(|(a, b)| a.to_bits() == b.to_bits());
    if same {
        Ok(())
    } else {
        Err(format!(
            "crossed: {} got a reply starting {:?}, want {:?}",
            req.what,
            &got[..got.len().min(3)],
            &req.want[..3]
        ))
    }
}

/// The error form: a text reason, then a close frame; returns (reason, close code).
pub fn read_refusal(ws: &mut Ws) -> Result<(String, u16), String> {
    let reason = match ws.read() {
        Ok(Message::Text(t)) => t.to_string(),
        other => return Err(format!("expected a text reason, got {other:?}")),
    };
    loop {
        match ws.read() {
            Ok(Message::Close(Some(f))) => return Ok((reason, u16::from(f.code))),
            Ok(Message::Close(None)) => {
                return Err(format!("close without a code after {reason:?}"))
            }
            Ok(_) => continue,
            Err(e) => return Err(format!("expected a close frame after {reason:?}, got {e}")),
        }
    }
}

/// A client frame as the wire carries it: FIN, `opcode`, masked with `mask` unless `None`.
pub fn raw_frame(opcode: u8, payload: &[u8], mask: Option<[u8; 4]>) -> Vec<u8> {
    let mut out = vec![0x80 | opcode];
    let bit = if mask.is_some() { 0x80 } else { 0 };
    match payload.len() {
        n if n < 126 => out.push(bit | n as u8),
        n if n <= 0xffff => {
            out.push(bit | 126);
            out.extend_from_slice(&(n as u16).to_be_bytes());
        }
        n => {
            out.push(bit | 127);
            out.extend_from_slice(&(n as u64).to_be_bytes());
        }
    }
    match mask {
        Some(m) => {
            out.extend_from_slice(&m);
            out.extend(payload.iter().enumerate().map(|(i, b)| b ^ m[i % 4]));
        }
        None => out.extend_from_slice(payload),
    }
    out
}

pub fn write_raw(ws: &mut Ws, bytes: &[u8]) -> Result<(), String> {
    ws.get_mut()
        .write_all(bytes)
        .map_err(|e| format!("raw write: {e}"))
}

/// One request on `ws`, its reply checked; counts it and its latency.
pub fn round_trip(shared: &Shared, ws: &mut Ws, req: &Request) -> Result<(), String> {
    shared.count_request();
    let t = Instant::now();
    ws.send(Message::binary(req.bytes.clone()))
        .map_err(|e| format!("{}: send: {e}", req.what))?;
    let bytes = read_answer(ws).map_err(|e| format!("{}: {e}", req.what))?;
    check_reply(&bytes, req)?;
    shared.count_reply(Some(t.elapsed()));
    Ok(())
}

/// A well-behaved client until the end: connections of 1–40 requests, each reply checked,
/// then a clean close or (as Python clients do at exit) a dropped socket.
pub fn well_behaved(shared: &Shared, client: usize) {
    let mut rng = Rng::new(shared.seed ^ ((client as u64) << 32));
    let mut seq = 0u64;
    while !shared.finished() {
        let mut ws = match connect(shared.addr, true) {
            Ok(ws) => ws,
            Err(e) => {
                shared.fail(format!("client {client}: {e}"));
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
        };
        for _ in 0..1 + rng.below(40) {
            if shared.finished() {
                break;
            }
            let req = request(&shared.policy, client, seq, &mut rng);
            seq += 1;
            if let Err(e) = round_trip(shared, &mut ws, &req) {
                shared.fail(e);
                break;
            }
        }
        if rng.chance(1, 2) {
            let _ = ws.close(None);
            while ws.read().is_ok() {}
        }
    }
}
