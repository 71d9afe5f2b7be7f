//! End-to-end behaviour of the websocket server with the fake policy.

mod common;

use common::*;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tungstenite::Message;
use vla_server::fake::{IMAGE_KEY, STATE_KEY};
use vla_server::{close_code, NdArray, Value, WireObservation};

#[test]
fn metadata_then_replies_with_openpi_keys() {
    let srv = start(small_policy(), |_| {});
    let (mut ws, meta) = connect(srv.addr);
    assert_eq!(meta.get("model_name"), Some(&Value::Str("fake".into())));
    assert_eq!(meta.get("chunk_size"), Some(&Value::Int(10)));
    assert_eq!(meta.get("action_dim"), Some(&Value::Int(7)));
    assert_eq!(meta.get("execution_horizon"), Some(&Value::Int(5)));
    let feats = meta.get("input_features").expect("input_features");
    assert!(
        feats.get(IMAGE_KEY).is_some()
            && feats.get(STATE_KEY).is_some()
            && feats.get("prompt").is_some()
    );

    let st: Vec<f32> = (0..8).map(|i| i as f32 * 0.5).collect();
    let reply = infer(&mut ws, obs(8, 8, &st, "abc").encode());
    let (shape, acts) = actions(&reply);
    assert_eq!(shape, vec![10, 7]);
    let want = small_policy().expected_actions(&st, 0.0, 3);
    for (a, b) in acts.iter().zip(&want) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    assert_eq!(reply.get("execution_horizon"), Some(&Value::Int(5)));
    let timing = reply.get("server_timing").expect("server_timing");
    assert!(matches!(timing.get("infer_ms"), Some(Value::Float(x)) if *x >= 0.0));
    assert!(
        timing.get("prev_total_ms").is_none(),
        "openpi omits prev_total_ms on the first reply"
    );
    assert!(matches!(
        reply.get("policy_timing").and_then(|p| p.get("infer_ms")),
        Some(Value::Float(_))
    ));

    // openpi-style names with '/' and a CHW float image work too
    let chw = WireObservation::new()
        .with(
            "observation/images/base",
            NdArray::from_f32(vec![3, 8, 8], &vec![0.5; 192]).unwrap(),
        )
        .with(
            "observation/state",
            NdArray::from_f32(vec![8], &st).unwrap(),
        );
    let reply = infer(&mut ws, chw.encode());
    let (_, acts) = actions(&reply);
    let want = small_policy().expected_actions(&st, 0.5, 0);
    assert!((acts[0] - want[0]).abs() < 1e-6);
    assert!(matches!(
        reply
            .get("server_timing")
            .and_then(|t| t.get("prev_total_ms")),
        Some(Value::Float(_))
    ));
    drop(ws);
    let stats = srv.stop();
    assert_eq!(stats.replies.load(std::sync::atomic::Ordering::Relaxed), 2);
    // dropping a client without a close frame (what Python clients do at exit) is not an error
    assert_eq!(stats.rejected.load(std::sync::atomic::Ordering::Relaxed), 0);
}

#[test]
fn bad_requests_get_a_reason_and_an_error_close_and_the_server_keeps_serving() {
    let srv = start(small_policy(), |c| c.max_message_bytes = 64 * 1024);
    let good = obs(8, 8, &state(1.0), "");
    let whole = good.encode();
    let cases: Vec<(&str, Message, &str, u16)> = vec![
        ("malformed msgpack", Message::binary(vec![0xc1, 0x00]), "invalid msgpack at byte 0", close_code::INVALID_PAYLOAD),
        (
            "truncated msgpack",
            Message::binary(whole[..whole.len() / 2].to_vec()),
            "truncated msgpack",
            close_code::INVALID_PAYLOAD,
        ),
        ("not a map", Message::binary(vec![0x93, 1, 2, 3]), "observation must be a msgpack map", close_code::INVALID_PAYLOAD),
        (
            "wrong-shape image",
            Message::binary(obs(4, 6, &state(1.0), "").encode()),
            "'observation.images.base': expected shape 8x8x3 (or 3x8x8), got [4, 6, 3]",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "wrong dtype image",
            Message::binary(
                good.clone().with(IMAGE_KEY, NdArray::new(vla_server::DType::I64, vec![1, 1, 3], vec![0; 24]).unwrap()).encode(),
            ),
            "'observation.images.base': expected an image array (uint8 or float in [0,1]), got ndarray <i8 [1, 1, 3]",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "missing key",
            Message::binary(
                WireObservation::new().with(IMAGE_KEY, NdArray::from_u8(vec![8, 8, 3], vec![0; 192]).unwrap()).encode(),
            ),
            "missing observation key 'observation.state' (got: observation.images.base)",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "NaN state",
            Message::binary(obs(8, 8, &[0.0, 1.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], "").encode()),
            "'observation.state': non-finite value (NaN) at flat index 2",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "wrong state length",
            Message::binary(obs(8, 8, &[0.0; 3], "").encode()),
            "'observation.state': expected shape [8], got [3]",
            close_code::INVALID_PAYLOAD,
        ),
        ("text frame", Message::text("hello"), "expected a binary msgpack frame", close_code::UNSUPPORTED_DATA),
        (
            "policy error",
            Message::binary(obs(8, 8, &state(1.0), "__fail__").encode()),
            "fake policy asked to fail",
            close_code::INTERNAL_ERROR,
        ),
        (
            "policy panic",
            Message::binary(obs(8, 8, &state(1.0), "__panic__").encode()),
            "policy panicked: fake policy asked to panic",
            close_code::INTERNAL_ERROR,
        ),
        (
            "oversize",
            Message::binary(vec![0u8; 100 * 1024]),
            "message of 102400 bytes exceeds the server limit of 65536 bytes",
            close_code::MESSAGE_TOO_BIG,
        ),
    ];
    for (what, msg, want_reason, want_code) in cases {
        let (mut ws, _) = connect(srv.addr);
        ws.send(msg).unwrap_or_else(|e| panic!("{what}: send: {e}"));
        let (reason, code) = expect_error(&mut ws);
        assert!(
            reason.contains(want_reason),
            "{what}: reason {reason:?} lacks {want_reason:?}"
        );
        assert_eq!(code, want_code, "{what}: close code ({reason})");
        // a new client is still served afterwards
        let (mut ok, _) = connect(srv.addr);
        let (shape, acts) = actions(&infer(&mut ok, obs(8, 8, &state(42.0), "").encode()));
        assert_eq!(shape, vec![10, 7], "{what}: follow-up client");
        assert_eq!(acts[0], 42.0, "{what}: follow-up client");
    }
    srv.stop();
}

#[test]
fn a_peer_dying_mid_frame_does_not_hurt_others() {
    let srv = start(small_policy(), |_| {});
    let (mut other, _) = connect(srv.addr);
    {
        let (mut ws, _) = connect(srv.addr);
        // a masked binary frame header announcing 1000 bytes, then only 10 of them
        let mut raw = vec![0x82, 0x80 | 126, 0x03, 0xe8, 1, 2, 3, 4];
        raw.extend_from_slice(&[0u8; 10]);
        ws.get_mut().write_all(&raw).unwrap();
    } // dropped: TCP closed mid-frame
    let (shape, _) = actions(&infer(&mut other, obs(8, 8, &state(1.0), "").encode()));
    assert_eq!(shape, vec![10, 7]);
    let (mut fresh, _) = connect(srv.addr);
    assert_eq!(
        actions(&infer(&mut fresh, obs(8, 8, &state(2.0), "").encode())).1[0],
        2.0
    );
    srv.stop();
}

fn http_get(addr: std::net::SocketAddr, path: &str) -> String {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    out
}

#[test]
fn healthz_answers_200_ok_on_the_same_port() {
    let srv = start(small_policy(), |_| {});
    let resp = http_get(srv.addr, "/healthz");
    assert!(resp.starts_with("HTTP/1.1 200 OK\r\n"), "{resp}");
    assert!(resp.ends_with("\r\n\r\nOK\n"), "{resp:?}");
    // a non-websocket request elsewhere is refused, and the server still works
    let other = http_get(srv.addr, "/");
    assert!(other.starts_with("HTTP/1.1 4"), "{other}");
    let (mut ws, _) = connect(srv.addr);
    assert_eq!(
        actions(&infer(&mut ws, obs(8, 8, &state(3.0), "").encode())).0,
        vec![10, 7]
    );
    srv.stop();
}

#[test]
fn connection_limit_refuses_with_503() {
    let srv = start(small_policy(), |c| c.max_connections = 1);
    let (_first, _) = connect(srv.addr);
    let resp = http_get(srv.addr, "/healthz");
    assert!(resp.starts_with("HTTP/1.1 503"), "{resp}");
    srv.stop();
}

#[test]
fn shutdown_closes_clients_with_going_away_and_returns() {
    let srv = start(small_policy(), |_| {});
    let (mut ws, _) = connect(srv.addr);
    let t = Instant::now();
    srv.shutdown.trigger();
    let code = loop {
        match ws.read() {
            Ok(Message::Close(Some(f))) => break u16::from(f.code),
            Ok(_) => continue,
            Err(e) => panic!("expected close, got {e}"),
        }
    };
    assert_eq!(code, close_code::GOING_AWAY);
    drop(ws);
    srv.stop();
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "shutdown took {:?}",
        t.elapsed()
    );
}
