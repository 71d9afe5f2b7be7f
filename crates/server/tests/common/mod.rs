#![allow(dead_code)]
//! Helpers shared by the integration tests: start a server on an ephemeral
//! port, connect a tungstenite client, build observations.

use std::net::{SocketAddr, TcpStream};
use std::thread::JoinHandle;
use std::time::Duration;
use tungstenite::{Message, WebSocket};
use vla_server::fake::{IMAGE_KEY, PROMPT_KEY, STATE_KEY};
use vla_server::{
    FakePolicy, NdArray, ServeConfig, ServeStats, ServedPolicy, Server, ShutdownHandle, Value,
    WireObservation,
};

pub struct Running {
    pub addr: SocketAddr,
    pub shutdown: ShutdownHandle,
    pub thread: Option<JoinHandle<ServeStats>>,
}

impl Running {
    pub fn stop(mut self) -> ServeStats {
        self.shutdown.trigger();
        self.thread
            .take()
            .expect("running")
            .join()
            .expect("server thread panicked")
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.shutdown.trigger();
    }
}

pub fn small_policy() -> FakePolicy {
    FakePolicy {
        image_size: (8, 8),
        state_dim: 8,
        chunk_size: 10,
        action_dim: 7,
        execution_horizon: 5,
        ..Default::default()
    }
}

pub fn start<P: ServedPolicy + 'static>(
    policy: P,
    tweak: impl FnOnce(&mut ServeConfig),
) -> Running {
    let mut config = ServeConfig::new("127.0.0.1", 0);
    tweak(&mut config);
    let server = Server::bind(config).expect("bind");
    let addr = server.local_addr();
    let shutdown = ShutdownHandle::new();
    let sd = shutdown.clone();
    let thread = std::thread::spawn(move || server.run(policy, &sd).expect("serve"));
    Running {
        addr,
        shutdown,
        thread: Some(thread),
    }
}

pub type Client = WebSocket<TcpStream>;

/// Connect and return the client plus the decoded metadata frame.
pub fn connect(addr: SocketAddr) -> (Client, Value) {
    let stream = TcpStream::connect(addr).expect("tcp connect");
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let (mut ws, _) = tungstenite::client(format!("ws://{addr}/"), stream).expect("ws handshake");
    let meta = match ws.read().expect("metadata frame") {
        Message::Binary(b) => vla_server::codec::decode(&b).expect("metadata decodes"),
        other => panic!("expected binary metadata, got {other:?}"),
    };
    (ws, meta)
}

pub fn obs(h: usize, w: usize, state: &[f32], prompt: &str) -> WireObservation {
    WireObservation::new()
        .with(
            IMAGE_KEY,
            NdArray::from_u8(vec![h, w, 3], vec![0u8; h * w * 3]).unwrap(),
        )
        .with(
            STATE_KEY,
            NdArray::from_f32(vec![state.len()], state).unwrap(),
        )
        .with(PROMPT_KEY, prompt)
}

pub fn state(first: f32) -> Vec<f32> {
    let mut s = vec![0.0f32; 8];
    s[0] = first;
    s
}

/// Send a request, expect a binary reply, return the decoded map.
pub fn infer(ws: &mut Client, bytes: Vec<u8>) -> Value {
    ws.send(Message::binary(bytes)).expect("send");
    match ws.read().expect("reply") {
        Message::Binary(b) => vla_server::codec::decode(&b).expect("reply decodes"),
        other => panic!("expected binary reply, got {other:?}"),
    }
}

/// The reply's actions as (shape, values).
pub fn actions(reply: &Value) -> (Vec<usize>, Vec<f32>) {
    match reply.get("actions") {
        Some(Value::NdArray(a)) => {
            assert_eq!(a.dtype.to_string(), "<f4", "actions dtype");
            (a.shape.clone(), a.to_f32_vec().unwrap())
        }
        other => panic!("actions missing or not an ndarray: {other:?}"),
    }
}

/// Expect the error protocol: a text frame with the reason, then a close frame.
pub fn expect_error(ws: &mut Client) -> (String, u16) {
    let text = match ws.read().expect("error text frame") {
        Message::Text(t) => t.to_string(),
        other => panic!("expected text reason, got {other:?}"),
    };
    assert!(!text.contains('\n'), "reason must be one line: {text:?}");
    loop {
        match ws.read() {
            Ok(Message::Close(Some(f))) => return (text, u16::from(f.code)),
            Ok(Message::Close(None)) => panic!("close frame without code"),
            Ok(_) => continue,
            Err(e) => panic!("expected close frame, got error {e}"),
        }
    }
}
