//! `vla horizon` on .npy files: the hand-worked matrices of crates/horizon/tests/alg_hand.rs,
//! given as a reduced p×p matrix and as a (layers, heads, p, keys) capture.

mod common;

use std::path::Path;

/// The TIED matrix of alg_hand.rs (p = 5): N_f = 3, N_b = 1, N = 3 at q = 0.9; at q = 0.4
/// R∩P is empty forward, N_b = 3 and N = p = 5.
#[rustfmt::skip]
const TIED: [f64; 25] = [
    1.0, 0.0, 0.0, 0.0, 0.0,
    0.0, 0.0, 1.0, 0.0, 0.0,
    0.0, 0.5, 0.5, 0.0, 0.0,
    0.0, 0.0, 0.0, 0.5, 0.5,
    0.0, 0.0, 0.0, 0.5, 0.5,
];

fn write_npy(path: &Path, descr: &str, shape: &[usize], body: Vec<u8>) {
    std::fs::write(path, common::npy(descr, shape, body)).unwrap();
}

fn vla(args: &[&str]) -> (bool, String, String) {
    let out = common::vla_command().args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn horizon_json(path: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["horizon", "--attention", path.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let (ok, stdout, stderr) = vla(&args);
    assert!(ok, "vla horizon failed: {stderr}");
    serde_json::from_str(stdout.trim()).unwrap()
}

#[test]
fn reduced_matrix_f64_gives_the_hand_computed_horizons() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.npy");
    write_npy(
        &path,
        "<f8",
        &[5, 5],
        TIED.iter().flat_map(|v| v.to_le_bytes()).collect(),
    );
    assert_eq!(
        horizon_json(&path, &[]),
        serde_json::json!({"horizon": 3, "forward": 3, "backward": 1})
    );
    assert_eq!(
        horizon_json(&path, &["--q", "0.4"]),
        serde_json::json!({"horizon": 5, "forward": 5, "backward": 3})
    );
}

#[test]
fn capture_f32_with_prefix_keys_gives_the_same_horizon() {
    // Two layers × one head, two prefix keys before the five action keys. Each layer holds half
    // the mass of the prefix keys, so the prefix must be cut before normalising.
    let (layers, p, keys) = (2, 5, 7);
    let mut capture = Vec::with_capacity(layers * p * keys);
    for _ in 0..layers {
        for row in TIED.chunks(p) {
            capture.extend([0.25f32, 0.25]);
            capture.extend(row.iter().map(|v| (*v * 0.5) as f32));
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("capture.npy");
    write_npy(
        &path,
        "<f4",
        &[layers, 1, p, keys],
        capture.iter().flat_map(|v| v.to_le_bytes()).collect(),
    );
    assert_eq!(
        horizon_json(&path, &[]),
        serde_json::json!({"horizon": 3, "forward": 3, "backward": 1})
    );
}

#[test]
fn bad_attention_files_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    type MakeFile = Box<dyn Fn(&Path)>;
    let cases: Vec<(&str, MakeFile, &str)> = vec![
        ("missing.npy", Box::new(|_| {}), "cannot read"),
        (
            "text.npy",
            Box::new(|p| std::fs::write(p, "not numpy").unwrap()),
            "missing the \\x93NUMPY magic",
        ),
        (
            "ints.npy",
            Box::new(|p| write_npy(p, "<i8", &[2, 2], vec![0; 32])),
            "is not little-endian float32 or float64",
        ),
        (
            "short.npy",
            Box::new(|p| write_npy(p, "<f4", &[5, 5], vec![0; 40])),
            "holds 40 bytes of data",
        ),
        (
            "rect.npy",
            Box::new(|p| write_npy(p, "<f4", &[2, 3], vec![0; 24])),
            "neither a square p×p matrix",
        ),
        (
            "zeros.npy",
            Box::new(|p| write_npy(p, "<f4", &[3, 3], vec![0; 36])),
            "row",
        ),
    ];
    for (name, make, expected) in cases {
        let path = dir.path().join(name);
        make(&path);
        let (ok, _, stderr) = vla(&["horizon", "--attention", path.to_str().unwrap(), "--json"]);
        assert!(!ok, "{name} should fail");
        assert_eq!(stderr.lines().count(), 1, "{name}: not one line: {stderr}");
        assert!(stderr.starts_with("error: "), "{name}: {stderr}");
        assert!(
            stderr.contains(expected),
            "{name}: `{expected}` not in {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    }
}

fn repo() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `vla infer --dump-attention X.safetensors` then `vla horizon --attention X.safetensors`:
/// the same horizon (and forward/backward counts) as `vla infer --json` decided, from a
/// dump of every denoising step (the file's step list picks AutoHorizon's capture step).
#[test]
fn a_dumped_capture_gives_the_horizon_infer_decided() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["tiny_f32_1cam", "tiny_bf16_3cam"] {
        let fixture = repo().join("tests/fixtures").join(name);
        let (model, inputs) = (
            fixture.join("checkpoint"),
            fixture.join("reference.safetensors"),
        );
        let dump = dir.path().join(format!("{name}.safetensors"));
        let (ok, stdout, stderr) = vla(&[
            "infer",
            "--model",
            model.to_str().unwrap(),
            "--inputs",
            inputs.to_str().unwrap(),
            "--capture-steps",
            "all",
            "--dump-attention",
            dump.to_str().unwrap(),
            "--json",
        ]);
        assert!(ok, "vla infer failed: {stderr}");
        let inferred: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        let from_file = horizon_json(&dump, &[]);
        for key in ["horizon", "forward", "backward"] {
            assert!(inferred[key].is_u64(), "{name}: infer printed no {key}");
            assert_eq!(from_file[key], inferred[key], "{name}: {key} differs");
        }
        // Another step of the same file is read from its own slice, not the first one.
        let other = horizon_json(&dump, &["--step", "0"]);
        assert!(other["horizon"].is_u64(), "{other}");
    }
}

#[test]
fn a_dump_without_the_asked_step_says_which_it_has() {
    let dir = tempfile::tempdir().unwrap();
    let fixture = repo().join("tests/fixtures/tiny_f32_1cam");
    let dump = dir.path().join("step2.safetensors");
    let (ok, _, stderr) = vla(&[
        "infer",
        "--model",
        fixture.join("checkpoint").to_str().unwrap(),
        "--inputs",
        fixture.join("reference.safetensors").to_str().unwrap(),
        "--dump-attention",
        dump.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let (ok, _, stderr) = vla(&[
        "horizon",
        "--attention",
        dump.to_str().unwrap(),
        "--step",
        "5",
    ]);
    assert!(!ok);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("denoising step 5 was not captured (captured: [2])"),
        "{stderr}"
    );
}
