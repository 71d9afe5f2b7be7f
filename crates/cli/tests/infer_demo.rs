//! `vla infer` on the committed demo checkpoint (weights/demo): the README's first command,
//! JSON output, seeds, `--noise`, `--attention-png`, and `--model owner/name` through a
//! Hugging Face hub cache built in a temp dir. Nothing here reaches the network: every run
//! gets an unreachable `HF_ENDPOINT`, and the hub tests run offline or against that address.

mod common;

use std::path::{Path, PathBuf};

use common::{json_actions, npy_f32};

fn demo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../weights/demo")
}

fn example() -> String {
    demo().join("example.png").to_str().unwrap().to_string()
}

/// Runs `vla ARGS` with `env` set (and no hub credentials or cache inherited).
fn vla_env(args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String, String) {
    let mut cmd = common::vla_command();
    cmd.args(args)
        .env_remove("HF_TOKEN")
        .env_remove("HF_HUB_CACHE")
        .env_remove("HF_HUB_OFFLINE")
        .env("HF_ENDPOINT", "http://127.0.0.1:9");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("run vla");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn infer(model: &str, extra: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String, String) {
    let image = example();
    let mut args = vec![
        "infer",
        "--model",
        model,
        "--image",
        &image,
        "--prompt",
        "pick up the red block",
        "--state",
        "0,0,0,0,0,0,0,0",
    ];
    args.extend_from_slice(extra);
    vla_env(&args, env)
}

fn ok(model: &str, extra: &[&str]) -> String {
    let (code, stdout, stderr) = infer(model, extra, &[]);
    assert_eq!(code, Some(0), "vla infer {extra:?} failed: {stderr}");
    stdout
}

fn demo_str() -> String {
    demo().to_str().unwrap().to_string()
}

fn json(extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["--json"];
    args.extend_from_slice(extra);
    serde_json::from_str(ok(&demo_str(), &args).trim()).expect("one JSON object")
}

#[test]
fn readme_command_prints_the_table_and_a_horizon() {
    let out = ok(&demo_str(), &[]);
    assert!(out.contains("  step │"), "{out}");
    assert!(out.contains("   49 │"), "50 rows: {out}");
    assert!(
        out.contains("chunk 50 × 7 · strategy autohorizon · execution horizon "),
        "{out}"
    );
    assert!(out.contains("timings: load "), "{out}");
}

#[test]
fn json_has_actions_and_horizon() {
    let v = json(&[]);
    let a = json_actions(&v);
    assert_eq!(a.len(), 50);
    assert!(a
        .iter()
        .all(|row| row.len() == 7 && row.iter().all(|x| x.is_finite())));
    let h = v["horizon"].as_u64().unwrap();
    assert!((1..=50).contains(&h), "{h}");
    assert!(v["forward"].is_u64() && v["backward"].is_u64());
    assert_eq!(v["captured_steps"], serde_json::json!([2]));
}

#[test]
fn seeds_reproduce_and_differ() {
    let a = json_actions(&json(&["--seed", "7"]));
    let b = json_actions(&json(&["--seed", "7"]));
    let c = json_actions(&json(&["--seed", "8"]));
    assert_eq!(a, b, "same seed, same chunk");
    assert_ne!(a, c, "different seeds, different chunks");
}

#[test]
fn noise_file_is_used() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("noise.npy");
    let noise: Vec<f32> = (0..50 * 32)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    std::fs::write(&path, npy_f32(&[50, 32], &noise)).unwrap();
    let p = path.to_str().unwrap();
    let with_file_seed0 = json_actions(&json(&["--noise", p, "--seed", "0"]));
    let with_file_seed9 = json_actions(&json(&["--noise", p, "--seed", "9"]));
    assert_eq!(
        with_file_seed0, with_file_seed9,
        "the file's noise, not the seed's"
    );
    assert_ne!(
        with_file_seed0,
        json_actions(&json(&["--seed", "0"])),
        "the file changes the chunk"
    );
}

#[test]
fn attention_png_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("attention.png");
    let out = ok(
        &demo_str(),
        &[
            "--attention-png",
            png.to_str().unwrap(),
            "--strategy",
            "static:10",
        ],
    );
    assert!(out.contains("execution horizon 10"), "{out}");
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let (w, h) = (
        u32::from_be_bytes(bytes[16..20].try_into().unwrap()),
        u32::from_be_bytes(bytes[20..24].try_into().unwrap()),
    );
    assert!(w > 600 && h > 300, "{w}×{h}");
}

// ---- --model owner/name through the hub cache --------------------------------------------

/// `HF_HOME/hub/models--lerobot--pi05_demo` holding the demo checkpoint as snapshot `commit`.
fn fake_cache(home: &Path, commit: &str, skip: &[&str]) {
    let repo = home.join("hub").join("models--lerobot--pi05_demo");
    let snapshot = repo.join("snapshots").join(commit);
    std::fs::create_dir_all(&snapshot).unwrap();
    std::fs::create_dir_all(repo.join("refs")).unwrap();
    std::fs::write(repo.join("refs").join("main"), commit).unwrap();
    for entry in std::fs::read_dir(demo()).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_str().unwrap().to_string();
        if !skip.contains(&name.as_str()) {
            std::fs::copy(&path, snapshot.join(name)).unwrap();
        }
    }
}

#[test]
fn hub_id_resolves_from_a_warm_cache_offline() {
    let home = tempfile::tempdir().unwrap();
    fake_cache(home.path(), "0123456789abcdef0123456789abcdef01234567", &[]);
    let hf_home = home.path().to_str().unwrap();
    for env in [
        vec![("HF_HOME", hf_home), ("HF_HUB_OFFLINE", "1")],
        // Online, but the hub is unreachable: the complete snapshot serves.
        vec![("HF_HOME", hf_home)],
    ] {
        let (code, stdout, stderr) = infer("lerobot/pi05_demo", &[], &env);
        assert_eq!(code, Some(0), "{env:?}: {stderr}");
        assert!(stdout.contains("execution horizon"), "{stdout}");
    }
    // HF_HUB_CACHE wins over HF_HOME.
    let (code, _, stderr) = infer(
        "lerobot/pi05_demo",
        &[],
        &[
            ("HF_HOME", "/no/such/home"),
            ("HF_HUB_CACHE", home.path().join("hub").to_str().unwrap()),
            ("HF_HUB_OFFLINE", "1"),
        ],
    );
    assert_eq!(code, Some(0), "{stderr}");
}

#[test]
fn hub_id_with_a_cold_cache_offline_says_what_to_download() {
    let home = tempfile::tempdir().unwrap();
    let hf_home = home.path().to_str().unwrap();
    let (code, stdout, stderr) = infer(
        "lerobot/pi05_libero",
        &[],
        &[("HF_HOME", hf_home), ("HF_HUB_OFFLINE", "1")],
    );
    assert_eq!(code, Some(1), "{stdout}");
    let expected = format!(
        "error: lerobot/pi05_libero: not in the local cache ({hf_home}/hub/models--lerobot--pi05_libero); \
         download it with `huggingface-cli download lerobot/pi05_libero` or set HF_HOME [HF_HUB_OFFLINE is set]"
    );
    assert_eq!(stderr.trim_end(), expected);

    // Online but unreachable: the same line, with the reason.
    let (code, _, stderr) = infer("lerobot/pi05_libero", &[], &[("HF_HOME", hf_home)]);
    assert_eq!(code, Some(1));
    let line = stderr.trim_end();
    assert_eq!(line.lines().count(), 1, "{line}");
    assert!(
        line.starts_with(expected.trim_end_matches(" [HF_HUB_OFFLINE is set]")),
        "{line}"
    );
    assert!(line.contains("[hub unreachable: "), "{line}");
}

#[test]
fn hub_cache_missing_the_weights_is_not_a_checkpoint() {
    let home = tempfile::tempdir().unwrap();
    fake_cache(home.path(), "abc", &["model.safetensors"]);
    let hf_home = home.path().to_str().unwrap();
    let (code, _, stderr) = infer(
        "lerobot/pi05_demo",
        &[],
        &[("HF_HOME", hf_home), ("HF_HUB_OFFLINE", "1")],
    );
    assert_eq!(code, Some(1));
    assert!(
        stderr.contains("not in the local cache")
            && stderr.contains("(cached snapshot lacks model.safetensors)"),
        "{stderr}"
    );
}

/// The README's first command: the trained push-v3 policy on its committed simulator frame.
/// Run as the README gives it (seeded noise: shapes only), then with lerobot's noise
/// (tests/fixtures/quickstart, made by tools/reference/make_quickstart_reference.py): the
/// actions must be lerobot 0.6.1's for the same frame, prompt, state and noise, and the
/// horizon the one an independent Python Alg. 1 (tools/reference/autohorizon_ref.py) reads
/// from lerobot's own attention.
#[test]
fn readme_quick_start_runs_the_trained_policy() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = root.join("weights/mw-push-v3-s4");
    let fixture = root.join("tests/fixtures/quickstart");
    let example: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("example.json")).unwrap())
            .unwrap();
    let state: Vec<String> = example["state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.to_string())
        .collect();
    let state = format!("--state={}", state.join(","));
    let image = model.join("example.png");
    let quick_start = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "infer",
            "--model",
            model.to_str().unwrap(),
            "--image",
            image.to_str().unwrap(),
            "--prompt",
            example["prompt"].as_str().unwrap(),
            &state,
            "--json",
        ];
        args.extend_from_slice(extra);
        let (code, stdout, stderr) = vla_env(&args, &[]);
        assert_eq!(code, Some(0), "{extra:?}: {stderr}");
        serde_json::from_str(&stdout).unwrap()
    };

    // The README's exact command (its own seeded noise).
    let json = quick_start(&[]);
    let actions = json_actions(&json);
    assert_eq!((actions.len(), actions[0].len()), (16, 4), "chunk 16 × 4");
    assert!(actions.iter().flatten().all(|x| x.is_finite()));
    let h = json["horizon"].as_u64().unwrap();
    assert!((1..=16).contains(&h), "{h}");

    // The same command with `--noise`: the flow-matching noise lerobot was given, so the chunk
    // and the attention AutoHorizon reads are comparable with lerobot's, not just their shapes.
    let reference: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture.join("reference.json")).unwrap())
            .unwrap();
    let noise = fixture.join("noise.npy");
    let json = quick_start(&["--noise", noise.to_str().unwrap()]);
    // Every value as f64; a JSON null (how a NaN or an infinity prints) becomes NaN.
    let flat = |v: &serde_json::Value| -> Vec<Vec<f64>> {
        v.as_array()
            .expect("an array of rows")
            .iter()
            .map(|row| {
                row.as_array()
                    .expect("a row is an array")
                    .iter()
                    .map(|x| x.as_f64().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect()
    };
    let got = flat(&json["actions"]);
    let want = flat(&reference["actions"]);
    assert_eq!(
        (got.len(), want.len()),
        (16, 16),
        "chunk length: engine {}, lerobot {}",
        got.len(),
        want.len()
    );
    let mut worst = 0.0f64;
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(
            (g.len(), w.len()),
            (4, 4),
            "action {i}: engine {g:?}, lerobot {w:?}"
        );
        for (x, y) in g.iter().zip(w) {
            assert!(
                x.is_finite() && y.is_finite(),
                "action {i}: non-finite value, engine {g:?}, lerobot {w:?}"
            );
            worst = worst.max((x - y).abs());
        }
    }
    eprintln!("quick start: max |actions - lerobot| = {worst:e}");
    assert!(
        worst <= 1e-4,
        "actions differ from lerobot's by {worst:e} (> 1e-4)"
    );
    let expected = &reference["autohorizon"];
    assert_eq!(
        json["captured_steps"],
        serde_json::json!([reference["capture_step"]])
    );
    assert_eq!(
        (&json["horizon"], &json["forward"], &json["backward"]),
        (
            &expected["horizon"],
            &expected["forward"],
            &expected["backward"]
        ),
        "horizon (forward, backward) against autohorizon_ref.py on lerobot's attention"
    );
}
