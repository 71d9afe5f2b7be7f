//! GR00T N1.5 through the same commands as π0.5, on the committed tiny fixture
//! (tools/reference/groot/make_groot_fixture.py): `vla infer --inputs` on both checkpoint
//! layouts against lerobot's actions and attention, `--dump-attention` read back by
//! `vla horizon`, the attention picture, the image + prompt + state path, and `vla bench`.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{json_actions, max_diff};
use safetensors::SafeTensors;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/groot_tiny")
}

fn vla(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut command = common::vla_command();
    command.args(args);
    for (flag, path) in paths {
        command.arg(flag).arg(path);
    }
    command.output().unwrap()
}

fn ok_json(output: &Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

fn f32_tensor(bytes: &[u8], key: &str) -> (Vec<usize>, Vec<f32>) {
    let st = SafeTensors::deserialize(bytes).unwrap();
    let view = st.tensor(key).unwrap();
    let values = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    (view.shape().to_vec(), values)
}

/// `--image` values for the fixture's two cameras, both the demo frame.
fn camera_args() -> [String; 2] {
    let frame = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../weights/demo/example.png");
    ["front", "wrist"].map(|camera| format!("{camera}={}", frame.display()))
}

#[test]
fn raw_inputs_give_lerobots_actions_and_attention_on_both_layouts() {
    let reference = std::fs::read(fixture().join("reference.safetensors")).unwrap();
    let (_, want_actions) = f32_tensor(&reference, "actions");
    let (sa_shape, self_attention) = f32_tensor(&reference, "self_attention");
    let (_, cross_attention) = f32_tensor(&reference, "cross_attention");
    let out = tempfile::tempdir().unwrap();
    for layout in ["isaac", "lerobot"] {
        let dump = out.path().join(format!("{layout}.safetensors"));
        let output = vla(
            &[
                "infer",
                "--json",
                "--capture-steps",
                "all",
                "--strategy",
                "autohorizon",
            ],
            &[
                ("--model", &fixture().join(layout)),
                ("--inputs", &fixture().join("reference.safetensors")),
                ("--eagle-config", &fixture().join("eagle/config.json")),
                ("--dump-attention", &dump),
            ],
        );
        let json = ok_json(&output);
        let actions: Vec<f32> = json_actions(&json)
            .iter()
            .flatten()
            .map(|&v| v as f32)
            .collect();
        let diff = max_diff(&actions, &want_actions);
        println!("{layout}: actions max |Δ| {diff:.2e}");
        assert!(diff <= 1e-4, "{layout}: actions max |Δ| {diff:e}");
        let horizon = json["horizon"].as_u64().unwrap();
        assert!((1..=16).contains(&horizon), "{horizon}");
        assert_eq!(json["captured_steps"], serde_json::json!([0, 1, 2, 3]));

        // The dump: the self-attention blocks' action rows over all 49 DiT tokens, and the
        // cross-attention beside it.
        let bytes = std::fs::read(&dump).unwrap();
        let (shape, got) = f32_tensor(&bytes, "attention");
        let (steps, blocks, heads, tokens) = (sa_shape[0], sa_shape[1], sa_shape[2], sa_shape[3]);
        assert_eq!(shape, [steps, blocks, heads, 16, tokens]);
        let want: Vec<f32> = self_attention
            .chunks_exact(tokens * tokens)
            .flat_map(|block| block[(tokens - 16) * tokens..].iter().copied())
            .collect();
        let diff = max_diff(&got, &want);
        println!("{layout}: self-attention action rows max |Δ| {diff:.2e}");
        assert!(diff <= 1e-5, "{layout}: attention max |Δ| {diff:e}");
        let (_, cross) = f32_tensor(&bytes, "cross_attention");
        let diff = max_diff(&cross, &cross_attention);
        println!("{layout}: cross-attention max |Δ| {diff:.2e}");
        assert!(diff <= 1e-5, "{layout}: cross-attention max |Δ| {diff:e}");

        // `vla horizon` on the dump decides as `vla infer` did.
        let decided = ok_json(&vla(&["horizon", "--json"], &[("--attention", &dump)]));
        assert_eq!(decided["horizon"].as_u64(), Some(horizon), "{decided}");
    }
}

#[test]
fn frames_prompt_and_state_run_with_the_picture_and_bad_input_is_refused() {
    let out = tempfile::tempdir().unwrap();
    let png = out.path().join("attention.png");
    let [front, wrist] = camera_args();
    let base = [
        "infer",
        "--json",
        "--image",
        &front,
        "--image",
        &wrist,
        "--prompt",
        "pick up the red block",
    ];
    let paths = [
        ("--model", fixture().join("lerobot")),
        ("--tokenizer", fixture().join("eagle")),
    ];
    let paths: Vec<(&str, &Path)> = paths.iter().map(|(f, p)| (*f, p.as_path())).collect();
    let mut with_png = paths.clone();
    with_png.push(("--attention-png", &png));
    let args: Vec<&str> = base
        .iter()
        .copied()
        .chain(["--state", "0.1,0.2,-0.3,0.4,0"])
        .collect();
    let json = ok_json(&vla(&args, &with_png));
    assert_eq!(json["chunk_size"], 16);
    assert_eq!(json["action_dim"], 4);
    let picture = std::fs::read(&png).unwrap();
    assert_eq!(&picture[1..4], b"PNG");

    // A state of the wrong length, and an intervention GR00T has no keys for: one line, exit 1.
    let short: Vec<&str> = base.iter().copied().chain(["--state", "0.1,0.2"]).collect();
    let output = vla(&short, &paths);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("expects 5"), "{stderr}");
    let edited: Vec<&str> = args
        .iter()
        .copied()
        .chain(["--intervention", "mask-lang"])
        .collect();
    let output = vla(&edited, &paths);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("GR00T") && stderr.contains("--intervention"),
        "{stderr}"
    );
}

/// `--tokenizer DIR` where DIR is the Eagle processor as lerobot's cache holds it (no
/// tokenizer.json): the same actions as with the fixture's tokenizer.json.
#[test]
fn the_eagle_processor_directory_of_lerobots_cache_is_a_tokenizer() {
    let slow = tempfile::tempdir().unwrap();
    for file in [
        "vocab.json",
        "merges.txt",
        "tokenizer_config.json",
        "config.json",
    ] {
        std::fs::copy(fixture().join("eagle").join(file), slow.path().join(file)).unwrap();
    }
    let [front, wrist] = camera_args();
    let args = [
        "infer",
        "--json",
        "--image",
        &front,
        "--image",
        &wrist,
        "--prompt",
        "pick up the red block",
        "--state",
        "0.1,0.2,-0.3,0.4,0",
    ];
    let run = |tokenizer: &Path| {
        let json = ok_json(&vla(
            &args,
            &[
                ("--model", &fixture().join("lerobot")),
                ("--tokenizer", tokenizer),
            ],
        ));
        json_actions(&json)
    };
    assert_eq!(run(slow.path()), run(&fixture().join("eagle")));
}

#[test]
fn bench_runs_groot_and_names_the_family() {
    let json = ok_json(&vla(
        &[
            "bench",
            "--runs",
            "1",
            "--warmup",
            "0",
            "--json",
            "--no-warm-load",
        ],
        &[
            ("--model", &fixture().join("isaac")),
            ("--inputs", &fixture().join("reference.safetensors")),
            ("--eagle-config", &fixture().join("eagle/config.json")),
        ],
    ));
    assert_eq!(json["family"], "GR00T N1.5");
    assert_eq!(json["denoising_steps"], 4);
    assert!(json["latency_ms"]["chunk"]["median"].as_f64().unwrap() > 0.0);
}
