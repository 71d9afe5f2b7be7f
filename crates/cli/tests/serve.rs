//! `vla serve` end to end: the built binary on a loopback port with the tiny checkpoint,
//! driven by a tungstenite client and vla-server's msgpack-numpy codec; replies compared with
//! `vla infer --json` on the same observation and seed.

mod common;

use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::json_actions;
use tungstenite::{Message, WebSocket};
use vla_kernels::test_support::max_abs_diff;
use vla_server::{close_code, DType, NdArray, Value, WireObservation};

const CAMERA: &str = "observation.images.base_0_rgb";
const STATE: [f32; 8] = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7, 0.05];
/// Every token id of `Task: pick up the bowl, State: …` (12-token prefix) is below the tiny
/// checkpoint's vocabulary of 512, although the test tokenizer has 576 entries: "the cup"
/// would give `▁cup,` = 515, which the model refuses (tested below).
const PROMPT: &str = "pick up the bowl";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}
fn checkpoint() -> PathBuf {
    repo().join("tests/fixtures/tiny_f32_1cam/checkpoint")
}
fn tokenizer() -> PathBuf {
    repo().join("crates/preprocess/tests/fixtures/tokenizer.json")
}

/// A running `vla serve`; killed (and reaped) on drop, so a failing test leaves no orphan.
struct ServerGuard {
    child: Option<Child>,
    addr: String,
}

impl ServerGuard {
    fn start(extra: &[&str]) -> ServerGuard {
        Self::start_model(&checkpoint(), &tokenizer(), extra)
    }

    fn start_model(model: &Path, tokenizer: &Path, extra: &[&str]) -> ServerGuard {
        let mut child = spawn_serve(model, tokenizer, extra);
        let stderr = child.stderr.take().unwrap();
        let mut guard = ServerGuard {
            child: Some(child),
            addr: String::new(),
        };
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                eprintln!("[vla serve] {line}");
                if let Some(addr) = line.strip_prefix("listening on ws://") {
                    let _ = tx.send(addr.to_string());
                }
            }
        });
        guard.addr = rx
            .recv_timeout(Duration::from_secs(120))
            .expect("vla serve did not print `listening on ws://…`");
        guard
    }

    fn connect(&self) -> (WebSocket<TcpStream>, Value) {
        let stream = TcpStream::connect(&self.addr).expect("tcp connect");
        stream
            .set_read_timeout(Some(Duration::from_secs(60)))
            .unwrap();
        let (mut ws, _) =
            tungstenite::client(format!("ws://{}/", self.addr), stream).expect("ws handshake");
        let meta = match ws.read().expect("metadata frame") {
            Message::Binary(b) => vla_server::codec::decode(&b).expect("metadata decodes"),
            other => panic!("expected binary metadata, got {other:?}"),
        };
        (ws, meta)
    }

    /// SIGTERM, then the exit status (within 10 s).
    fn terminate(mut self) -> std::process::ExitStatus {
        let mut child = self.child.take().unwrap();
        let ok = Command::new("kill")
            .arg("-TERM")
            .arg(child.id().to_string())
            .status()
            .expect("kill");
        assert!(ok.success());
        exit_within(&mut child, Duration::from_secs(10))
            .expect("vla serve did not stop within 10 s of SIGTERM")
    }
}

/// `vla serve` of `model` on an ephemeral loopback port, stderr piped.
fn spawn_serve(model: &Path, tokenizer: &Path, extra: &[&str]) -> Child {
    common::vla_command()
        .arg("serve")
        .arg("--model")
        .arg(model)
        .arg("--tokenizer")
        .arg(tokenizer)
        .args(["--host", "127.0.0.1", "--port", "0"])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn vla serve")
}

/// The exit status of `child` if it exits within `limit`; else it is killed and reaped.
fn exit_within(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return Some(status);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl Drop for ServerGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Deterministic 40×30 (W×H) RGB frame: not the model resolution, so resizing is exercised.
fn frame() -> (usize, usize, Vec<u8>) {
    let (w, h) = (40usize, 30usize);
    let data = (0..w * h * 3)
        .map(|i| ((i * 37 + (i / 7) * 11) % 256) as u8)
        .collect();
    (w, h, data)
}

/// A temporary directory holding [`frame`] as `frame.png`: (directory, PNG path).
fn frame_png(tag: &str) -> (PathBuf, PathBuf) {
    let dir = temp_dir(tag);
    let (w, h, hwc) = frame();
    let png = dir.join("frame.png");
    image::RgbImage::from_raw(w as u32, h as u32, hwc)
        .unwrap()
        .save(&png)
        .unwrap();
    (dir, png)
}

fn hwc_to_chw(w: usize, h: usize, hwc: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; hwc.len()];
    for p in 0..w * h {
        for c in 0..3 {
            out[c * w * h + p] = hwc[p * 3 + c];
        }
    }
    out
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vla-serve-test-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `vla infer --json` on the frame (as a PNG), PROMPT and STATE with `seed`: (actions, horizon).
fn vla_infer(png: &Path, seed: u64, extra: &[&str]) -> (Vec<Vec<f64>>, u64) {
    let image = png.display().to_string();
    let model = (checkpoint(), tokenizer());
    vla_infer_with(&model, &[&image], PROMPT, &STATE, seed, extra)
}

/// `vla infer --json` of `(checkpoint, tokenizer)` on `--image` arguments, a prompt and a state.
fn vla_infer_with(
    (model, tokenizer): &(PathBuf, PathBuf),
    images: &[&str],
    prompt: &str,
    state: &[f32],
    seed: u64,
    extra: &[&str],
) -> (Vec<Vec<f64>>, u64) {
    let state: Vec<String> = state.iter().map(|v| v.to_string()).collect();
    let mut command = common::vla_command();
    command
        .arg("infer")
        .arg("--model")
        .arg(model)
        .arg("--tokenizer")
        .arg(tokenizer);
    for image in images {
        command.args(["--image", image]);
    }
    let out = command
        .args([
            "--prompt",
            prompt,
            "--state",
            &state.join(","),
            "--seed",
            &seed.to_string(),
            "--json",
        ])
        .args(extra)
        .output()
        .expect("run vla infer");
    assert!(
        out.status.success(),
        "vla infer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("vla infer --json output");
    let actions = json_actions(&json);
    (actions, json["horizon"].as_u64().unwrap())
}

fn request(ws: &mut WebSocket<TcpStream>, obs: &WireObservation) -> Value {
    ws.send(Message::binary(obs.encode())).expect("send");
    match ws.read().expect("reply") {
        Message::Binary(b) => vla_server::codec::decode(&b).expect("reply decodes"),
        Message::Text(t) => panic!("server refused the request: {t}"),
        other => panic!("expected a binary reply, got {other:?}"),
    }
}

fn actions_of(reply: &Value) -> (Vec<usize>, Vec<f32>) {
    match reply.get("actions") {
        Some(Value::NdArray(a)) => {
            assert_eq!(a.dtype.to_string(), "<f4", "actions must be float32");
            (a.shape.clone(), a.to_f32_vec().unwrap())
        }
        other => panic!("actions missing or not an ndarray: {other:?}"),
    }
}

fn int(v: Option<&Value>) -> i64 {
    match v {
        Some(Value::Int(i)) => *i,
        other => panic!("expected an int, got {other:?}"),
    }
}

fn assert_same_actions(got: &[f32], want: &[Vec<f64>], what: &str) {
    let want: Vec<f64> = want.iter().flatten().copied().collect();
    let max = max_abs_diff(what, got, &want);
    assert!(max <= 1e-6, "{what}: max |server - vla infer| = {max}");
}

fn base_obs(image: NdArray) -> WireObservation {
    WireObservation::new()
        .with(CAMERA, image)
        .with(
            "observation.state",
            NdArray::from_f32(vec![8], &STATE).unwrap(),
        )
        .with("prompt", PROMPT)
}

#[test]
fn replies_match_vla_infer_seed_by_seed_and_sigterm_exits_cleanly() {
    let (dir, png) = frame_png("parity");
    let (w, h, hwc) = frame();

    let server = ServerGuard::start(&["--seed", "7"]);
    let (mut ws, meta) = server.connect();
    assert_eq!(int(meta.get("chunk_size")), 10);
    assert_eq!(int(meta.get("action_dim")), 7);
    assert_eq!(int(meta.get("execution_horizon")), 10);
    assert_eq!(
        meta.get("model_name"),
        Some(&Value::Str("tiny_f32_1cam".into()))
    );
    assert_eq!(
        meta.get("strategy"),
        Some(&Value::Str("autohorizon".into()))
    );
    assert_eq!(
        meta.get("camera_features"),
        Some(&Value::Array(vec![Value::Str(CAMERA.into())]))
    );
    assert_eq!(int(meta.get("seed")), 7);
    let features = meta.get("input_features").expect("input_features");
    let shape = |name: &str| features.get(name).and_then(|f| f.get("shape")).cloned();
    let ints = |v: &[i64]| Some(Value::Array(v.iter().map(|&i| Value::Int(i)).collect()));
    assert_eq!(shape(CAMERA), ints(&[28, 28, 3]));
    assert_eq!(shape("observation.state"), ints(&[8]));
    assert_eq!(
        features.get("prompt").and_then(|f| f.get("dtype")),
        Some(&Value::Str("str".into()))
    );

    // 1st reply (seed 7): uint8 HWC, lerobot names.
    let reply = request(
        &mut ws,
        &base_obs(NdArray::from_u8(vec![h, w, 3], hwc.clone()).unwrap()),
    );
    let keys: Vec<&str> = match &reply {
        Value::Map(m) => m.iter().map(|(k, _)| k.as_str()).collect(),
        _ => unreachable!(),
    };
    assert_eq!(
        keys,
        [
            "actions",
            "execution_horizon",
            "policy_timing",
            "server_timing",
            "noise_seed"
        ]
    );
    assert_eq!(int(reply.get("noise_seed")), 7);
    let (shape, acts) = actions_of(&reply);
    assert_eq!(shape, [10, 7]);
    let (want, horizon) = vla_infer(&png, 7, &[]);
    assert_same_actions(&acts, &want, "seed 7, uint8 HWC");
    assert_eq!(int(reply.get("execution_horizon")) as u64, horizon);
    assert!(
        matches!(reply.get("policy_timing").and_then(|t| t.get("infer_ms")), Some(Value::Float(x)) if *x > 0.0)
    );
    assert!(matches!(
        reply.get("server_timing").and_then(|t| t.get("infer_ms")),
        Some(Value::Float(_))
    ));

    // 2nd reply (seed 8): uint8 CHW with a batch dim, openpi '/' names, from a second client.
    let (mut ws2, _) = server.connect();
    let chw = WireObservation::new()
        .with(
            "observation/images/base_0_rgb",
            NdArray::from_u8(vec![1, 3, h, w], hwc_to_chw(w, h, &hwc)).unwrap(),
        )
        .with(
            "observation/state",
            NdArray::from_f32(vec![1, 8], &STATE).unwrap(),
        )
        .with("prompt", PROMPT);
    let (_, acts) = actions_of(&request(&mut ws2, &chw));
    assert_same_actions(
        &acts,
        &vla_infer(&png, 8, &[]).0,
        "seed 8, uint8 CHW, '/' names",
    );

    // 3rd reply (seed 9): float HWC in [0, 1] is the same frame after round(x*255).
    let floats: Vec<f32> = hwc.iter().map(|&b| b as f32 / 255.0).collect();
    let (_, acts) = actions_of(&request(
        &mut ws,
        &base_obs(NdArray::from_f32(vec![h, w, 3], &floats).unwrap()),
    ));
    assert_same_actions(&acts, &vla_infer(&png, 9, &[]).0, "seed 9, float HWC");

    drop((ws, ws2));
    let status = server.terminate();
    assert!(
        status.success(),
        "vla serve exited with {status} after SIGTERM"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn static_strategy_sets_the_horizon_and_a_missing_camera_is_masked() {
    let server = ServerGuard::start(&["--strategy", "static:3"]);
    let (mut ws, meta) = server.connect();
    assert_eq!(int(meta.get("execution_horizon")), 3);
    assert_eq!(meta.get("strategy"), Some(&Value::Str("static:3".into())));
    let obs = WireObservation::new()
        .with(
            "observation.state",
            NdArray::from_f32(vec![8], &STATE).unwrap(),
        )
        .with("prompt", PROMPT);
    let reply = request(&mut ws, &obs);
    assert_eq!(int(reply.get("execution_horizon")), 3);
    assert_eq!(actions_of(&reply).0, [10, 7]);
}

fn expect_refusal(ws: &mut WebSocket<TcpStream>) -> (String, u16) {
    let text = match ws.read().expect("error text frame") {
        Message::Text(t) => t.to_string(),
        other => panic!("expected a text reason, got {other:?}"),
    };
    assert!(!text.contains('\n'), "reason must be one line: {text:?}");
    loop {
        match ws.read() {
            Ok(Message::Close(Some(f))) => return (text, u16::from(f.code)),
            Ok(Message::Close(None)) => panic!("close frame without a code"),
            Ok(_) => continue,
            Err(e) => panic!("expected a close frame after {text:?}, got error {e}"),
        }
    }
}

#[test]
fn bad_requests_get_a_reason_and_the_next_client_is_served() {
    let server = ServerGuard::start(&["--max-message-bytes", "65536"]);
    let (w, h, hwc) = frame();
    let good = base_obs(NdArray::from_u8(vec![h, w, 3], hwc).unwrap());
    let whole = good.encode();
    let mut nan_state = STATE;
    nan_state[2] = f32::NAN;
    let bad = |o: WireObservation| Message::binary(o.encode());
    let cases: Vec<(&str, Message, &str, u16)> = vec![
        (
            "malformed msgpack",
            Message::binary(vec![0xc1, 0x00]),
            "invalid msgpack at byte 0",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "truncated msgpack",
            Message::binary(whole[..whole.len() / 2].to_vec()),
            "truncated msgpack",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "wrong-shape image",
            bad(good.clone().with(
                CAMERA,
                NdArray::from_u8(vec![28, 28, 4], vec![0; 28 * 28 * 4]).unwrap(),
            )),
            "'observation.images.base_0_rgb': expected shape HxWx3 or 3xHxW, got [28, 28, 4]",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "wrong-dtype image",
            bad(good.clone().with(
                CAMERA,
                NdArray::new(DType::I64, vec![1, 1, 3], vec![0; 24]).unwrap(),
            )),
            "expected an image array",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "missing prompt",
            bad(WireObservation::new().with(
                "observation.state",
                NdArray::from_f32(vec![8], &STATE).unwrap(),
            )),
            "missing observation key 'prompt' (got: observation.state)",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "missing state",
            bad(WireObservation::new().with("prompt", PROMPT)),
            "missing observation key 'observation.state'",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "wrong state length",
            bad(good.clone().with(
                "observation.state",
                NdArray::from_f32(vec![3], &[0.0; 3]).unwrap(),
            )),
            "'observation.state': expected shape [8], got [3]",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "NaN state",
            bad(good.clone().with(
                "observation.state",
                NdArray::from_f32(vec![8], &nan_state).unwrap(),
            )),
            "'observation.state': non-finite value (NaN) at flat index 2",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "unknown camera",
            bad(good.clone().with(
                "observation/images/wrist",
                NdArray::from_u8(vec![2, 2, 3], vec![0; 12]).unwrap(),
            )),
            "'observation/images/wrist': not a camera of this checkpoint",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "token id outside the checkpoint's vocabulary",
            bad(good.clone().with("prompt", "pick up the cup")),
            "token 5 is id 515, outside the vocabulary [0, 512)",
            close_code::INVALID_PAYLOAD,
        ),
        (
            "oversize",
            Message::binary(vec![0u8; 100 * 1024]),
            "message of 102400 bytes exceeds the server limit of 65536 bytes",
            close_code::MESSAGE_TOO_BIG,
        ),
    ];
    for (what, message, reason, code) in cases {
        let (mut ws, _) = server.connect();
        ws.send(message).expect("send");
        let (text, got_code) = expect_refusal(&mut ws);
        assert!(
            text.contains(reason),
            "{what}: reason {text:?} lacks {reason:?}"
        );
        assert_eq!(got_code, code, "{what}: close code ({text})");
    }
    // A new client is served normally afterwards.
    let (mut ws, _) = server.connect();
    let reply = request(&mut ws, &good);
    assert_eq!(actions_of(&reply).0, [10, 7]);
}

/// `--max-pending-requests` reaches the server's settings: 0 (every request refused) is an
/// error before the model is loaded, naming the setting.
/// `--intervention` reaches the served chunks: the replies are `vla infer --intervention`'s,
/// seed for seed, and differ from the unedited policy's; GR00T refuses it before serving.
#[test]
fn intervention_is_served_like_vla_infer() {
    let (dir, png) = frame_png("intervention");
    let (w, h, hwc) = frame();
    let obs = base_obs(NdArray::from_u8(vec![h, w, 3], hwc).unwrap());
    for intervention in ["mask-lang", "var-l:0.5"] {
        let server = ServerGuard::start(&["--seed", "5", "--intervention", intervention]);
        let (mut ws, _) = server.connect();
        let (_, acts) = actions_of(&request(&mut ws, &obs));
        let edited = vla_infer(&png, 5, &["--intervention", intervention]).0;
        assert_same_actions(&acts, &edited, intervention);
        let plain = vla_infer(&png, 5, &[]).0;
        let flat = |rows: &[Vec<f64>]| -> Vec<f64> { rows.iter().flatten().copied().collect() };
        let moved = max_abs_diff(intervention, &flat(&plain), &flat(&edited));
        assert!(
            moved > 1e-4,
            "{intervention} left the actions unchanged ({moved})"
        );
    }

    let fixture = repo().join("tests/fixtures/groot_tiny");
    let stderr = refused_at_start(
        &fixture.join("lerobot"),
        &fixture.join("eagle"),
        &["--intervention", "mask-lang"],
    );
    assert!(
        stderr.contains("--intervention")
            && stderr.contains("GR00T")
            && !stderr.contains("listening"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// The stderr of a `vla serve` that must exit with a failure instead of serving.
fn refused_at_start(model: &Path, tokenizer: &Path, extra: &[&str]) -> String {
    let mut child = spawn_serve(model, tokenizer, extra);
    let status = exit_within(&mut child, Duration::from_secs(60))
        .unwrap_or_else(|| panic!("vla serve {extra:?} started serving"));
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(
        !status.success(),
        "vla serve {extra:?} exited with {status}"
    );
    stderr
}

#[test]
fn max_pending_requests_of_zero_is_refused_at_start() {
    let stderr = refused_at_start(
        &checkpoint(),
        &tokenizer(),
        &["--max-pending-requests", "0"],
    );
    assert!(
        stderr.contains("max_pending_requests is 0") && !stderr.contains("loaded in"),
        "{stderr}"
    );
}

/// A GR00T N1.5 checkpoint (LeRobot layout, with lerobot's processors) behind the same
/// protocol: metadata from its processors, replies equal to `vla infer` seed by seed, with an
/// AutoHorizon execution horizon from GR00T's action self-attention.
#[test]
fn groot_checkpoint_is_served_like_pi05() {
    let fixture = repo().join("tests/fixtures/groot_tiny");
    let model = (fixture.join("lerobot"), fixture.join("eagle"));
    let (dir, png) = frame_png("groot");
    let (w, h, hwc) = frame();
    let state = [0.5f32, -1.0, 2.0, 0.0, 1.5];
    let prompt = "pick up the red block";

    let server = ServerGuard::start_model(&model.0, &model.1, &["--seed", "3"]);
    let (mut ws, meta) = server.connect();
    assert_eq!(int(meta.get("chunk_size")), 16);
    assert_eq!(int(meta.get("action_dim")), 4);
    let cameras = ["observation.images.front", "observation.images.wrist"];
    assert_eq!(
        meta.get("camera_features"),
        Some(&Value::Array(
            cameras.iter().map(|c| Value::Str(c.to_string())).collect()
        ))
    );
    let features = meta.get("input_features").expect("input_features");
    let shape = |name: &str| features.get(name).and_then(|f| f.get("shape")).cloned();
    let ints = |v: &[i64]| Some(Value::Array(v.iter().map(|&i| Value::Int(i)).collect()));
    assert_eq!(shape("observation.state"), ints(&[5]));
    assert_eq!(shape(cameras[0]), ints(&[56, 56, 3]));

    let frame_value = || NdArray::from_u8(vec![h, w, 3], hwc.clone()).unwrap();
    let obs = WireObservation::new()
        .with(cameras[0], frame_value())
        .with(cameras[1], frame_value())
        .with(
            "observation.state",
            NdArray::from_f32(vec![5], &state).unwrap(),
        )
        .with("prompt", prompt);
    let reply = request(&mut ws, &obs);
    let (shape, acts) = actions_of(&reply);
    assert_eq!(shape, [16, 4]);
    let image = png.display().to_string();
    let images = [format!("front={image}"), format!("wrist={image}")];
    let images: Vec<&str> = images.iter().map(String::as_str).collect();
    let (want, horizon) = vla_infer_with(&model, &images, prompt, &state, 3, &[]);
    assert_same_actions(&acts, &want, "GR00T, seed 3");
    assert_eq!(int(reply.get("execution_horizon")) as u64, horizon);
    assert!((1..=16).contains(&horizon));

    // A missing camera is refused with a reason (GR00T's prompt holds one image per camera).
    let partial = WireObservation::new()
        .with(cameras[0], frame_value())
        .with(
            "observation.state",
            NdArray::from_f32(vec![5], &state).unwrap(),
        )
        .with("prompt", prompt);
    ws.send(Message::binary(partial.encode())).expect("send");
    let (reason, code) = expect_refusal(&mut ws);
    assert!(reason.contains("missing: wrist"), "{reason}");
    assert_eq!(code, close_code::INVALID_PAYLOAD);
    drop(ws);
    let _ = std::fs::remove_dir_all(dir);
}

/// An observation carrying `rtc_prefix` (robot units) and `rtc_delay` is guided as `vla infer
/// --rtc-prefix … --rtc-delay …` is, with the server's start-up RTC options; one without them is
/// the plain reply; a prefix without a delay (or of the wrong width) is refused with a reason.
#[test]
fn rtc_remainders_in_observations_are_served_like_vla_infer() {
    let (dir, png) = frame_png("rtc");
    let (w, h, hwc) = frame();
    let image = NdArray::from_u8(vec![h, w, 3], hwc).unwrap();
    let settings = ["--rtc-horizon", "4", "--rtc-schedule", "exp"];
    let server = ServerGuard::start(&[&["--seed", "9"][..], &settings[..]].concat());
    let (mut ws, meta) = server.connect();
    let action_dim = int(meta.get("action_dim")) as usize;
    // The remainder: the tail of a reply, as an asynchronous client would send it back.
    let (_, first) = actions_of(&request(&mut ws, &base_obs(image.clone())));
    let rows = 5;
    let tail = &first[first.len() - rows * action_dim..];
    let prev = dir.join("prev.npy");
    std::fs::write(&prev, common::npy_f32(&[rows, action_dim], tail)).unwrap();
    let obs = base_obs(image.clone())
        .with(
            "rtc_prefix",
            NdArray::from_f32(vec![rows, action_dim], tail).unwrap(),
        )
        .with("rtc_delay", Value::Int(2));
    let (_, guided) = actions_of(&request(&mut ws, &obs));
    let prev_arg = prev.display().to_string();
    let rtc = [
        &["--rtc-prefix", &prev_arg, "--rtc-delay", "2"][..],
        &settings[..],
    ]
    .concat();
    let want = vla_infer(&png, 10, &rtc).0;
    assert_same_actions(&guided, &want, "rtc");
    let plain = vla_infer(&png, 10, &[]).0;
    let flat: Vec<f64> = plain.iter().flatten().copied().collect();
    assert!(
        max_abs_diff("rtc moved", &guided, &flat) > 1e-3,
        "RTC changed nothing"
    );

    for (bad, reason) in [
        (
            base_obs(image.clone()).with(
                "rtc_prefix",
                NdArray::from_f32(vec![rows, action_dim], tail).unwrap(),
            ),
            "without 'rtc_delay'",
        ),
        (
            base_obs(image.clone())
                .with(
                    "rtc_prefix",
                    NdArray::from_f32(vec![1, action_dim + 1], &vec![0.0; action_dim + 1]).unwrap(),
                )
                .with("rtc_delay", Value::Int(1)),
            "in the robot's units",
        ),
        (
            base_obs(image.clone()).with("rtc_delay", Value::Int(1)),
            "without 'rtc_prefix'",
        ),
    ] {
        // A refused request closes its connection (with the reason); each gets its own.
        let (mut ws, _) = server.connect();
        ws.send(Message::binary(bad.encode())).expect("send");
        let (text, _) = expect_refusal(&mut ws);
        assert!(text.contains(reason), "{text}");
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// openpi's LIBERO client sends `observation/image` and `observation/wrist_image`; with
/// `--camera-map` they feed the checkpoint's base and left-wrist cameras exactly as
/// `vla infer --image base_0_rgb=… --image left_wrist_0_rgb=…` does (the right wrist masked, as
/// openpi's `LiberoInputs` masks it), and without the map the server refuses rather than
/// masking every camera.
#[test]
fn camera_map_feeds_openpi_libero_keys_into_the_checkpoint_cameras() {
    let model = (
        repo().join("tests/fixtures/tiny_bf16_3cam/checkpoint"),
        tokenizer(),
    );
    let dir = temp_dir("camera-map");
    let (w, h, hwc) = frame();
    let wrist: Vec<u8> = hwc.iter().rev().map(|v| v.wrapping_mul(3)).collect();
    let (base_png, wrist_png) = (dir.join("base.png"), dir.join("wrist.png"));
    for (path, data) in [(&base_png, &hwc), (&wrist_png, &wrist)] {
        image::RgbImage::from_raw(w as u32, h as u32, data.clone())
            .unwrap()
            .save(path)
            .unwrap();
    }
    let obs = WireObservation::new()
        .with(
            "observation/image",
            NdArray::from_u8(vec![h, w, 3], hwc.clone()).unwrap(),
        )
        .with(
            "observation/wrist_image",
            NdArray::from_u8(vec![h, w, 3], wrist.clone()).unwrap(),
        )
        .with(
            "observation/state",
            NdArray::from_f32(vec![8], &STATE).unwrap(),
        )
        .with("prompt", PROMPT);
    let libero = [
        "--camera-map",
        "observation/image=base_0_rgb",
        "--camera-map",
        "observation/wrist_image=left_wrist_0_rgb",
    ];
    let server = ServerGuard::start_model(&model.0, &model.1, &libero);
    let (mut ws, _) = server.connect();
    let served = actions_of(&request(&mut ws, &obs)).1;
    let base = format!("base_0_rgb={}", base_png.display());
    let left = format!("left_wrist_0_rgb={}", wrist_png.display());
    let want = vla_infer_with(&model, &[&base, &left], PROMPT, &STATE, 0, &[]).0;
    assert_same_actions(&served, &want, "LIBERO keys through --camera-map");
    // The slots matter: the same frames in swapped cameras give another chunk.
    let swapped_base = format!("base_0_rgb={}", wrist_png.display());
    let swapped_left = format!("left_wrist_0_rgb={}", base_png.display());
    let swapped = vla_infer_with(
        &model,
        &[&swapped_base, &swapped_left],
        PROMPT,
        &STATE,
        0,
        &[],
    )
    .0;
    let flat: Vec<f64> = swapped.iter().flatten().copied().collect();
    assert!(
        max_abs_diff("swapped cameras", &served, &flat) > 1e-3,
        "swapping the cameras should change the chunk"
    );
    drop(ws);
    drop(server);

    let unmapped = ServerGuard::start_model(&model.0, &model.1, &[]);
    let (mut ws, _) = unmapped.connect();
    ws.send(Message::binary(obs.encode())).expect("send");
    let (reason, code) = expect_refusal(&mut ws);
    assert_eq!(code, close_code::INVALID_PAYLOAD, "{reason}");
    assert!(
        reason.contains("'observation/image'") && reason.contains("--camera-map"),
        "{reason}"
    );
    let bad = refused_at_start(
        &model.0,
        &model.1,
        &["--camera-map", "observation/image=wrist"],
    );
    assert!(
        bad.contains("'wrist' is not a camera of this checkpoint"),
        "{bad}"
    );
    let _ = std::fs::remove_dir_all(dir);
}
