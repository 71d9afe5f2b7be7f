//! `vla infer` end to end on directories laid out as published checkpoints are, against what
//! their producers compute (tools/reference/make_pipeline_fixtures.py):
//!
//! * like `lerobot/pi05_base`: names without `model.`, the embedding only as `lm_head`, f32,
//!   no stats, no tokenizer file — the preprocessor's `tokenizer_name`
//!   (google/paligemma-3b-pt-224) is found in the hub cache;
//! * an openpi conversion: 5-field config.json, `assets/<robot>/`, `.model` tokenizer.
//!
//! Nothing reaches the network: the hub is an unreachable address and the cache a temp dir.

mod common;

use std::path::{Path, PathBuf};

use common::{json_actions, max_diff, npy_f32};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

const TASK: &str = "put the_red block\nin the bowl  ";

fn reference(dir: &Path, name: &str) -> (Vec<usize>, Vec<f32>) {
    let tensors = candle_core::safetensors::load(
        dir.join("reference.safetensors"),
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let t = &tensors[name];
    (
        t.dims().to_vec(),
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
    )
}

fn csv(values: &[f32]) -> String {
    values
        .iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

/// Runs `vla infer --json` on fixture `name` with its reference noise and state.
fn infer(
    name: &str,
    model: &Path,
    extra: &[&str],
    env: &[(&str, &Path)],
) -> (Option<i32>, String, String) {
    let dir = fixture(name);
    let tmp = tempfile::tempdir().unwrap();
    let (shape, noise) = reference(&dir, "noise");
    let noise_file = tmp.path().join("noise.npy");
    std::fs::write(&noise_file, npy_f32(&shape[1..], &noise)).unwrap();
    let (_, state) = reference(&dir, "state");
    let state = csv(&state);
    let mut cmd = common::vla_command();
    cmd.arg("infer")
        .arg("--model")
        .arg(model)
        .args(["--prompt", TASK, "--state", &state, "--json", "--noise"])
        .arg(&noise_file)
        .args(extra)
        .current_dir(&dir)
        .env_remove("HF_TOKEN")
        .env_remove("HF_HOME")
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_ENDPOINT", "http://127.0.0.1:9")
        .env("HF_HUB_CACHE", tmp.path().join("empty-cache"));
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn actions_of(stdout: &str) -> Vec<f32> {
    let json: serde_json::Value = serde_json::from_str(stdout).expect("JSON output");
    json_actions(&json)
        .into_iter()
        .flatten()
        .map(|v| v as f32)
        .collect()
}

/// A hub cache holding `google/paligemma-3b-pt-224` with the test tokenizer as its tokenizer.json.
fn paligemma_cache(root: &Path) -> PathBuf {
    let repo = root.join("models--google--paligemma-3b-pt-224");
    let commit = "8d2f7bc9c15d71a00c14f9eed7f9f6b6b7c0a7f1";
    let snapshot = repo.join("snapshots").join(commit);
    std::fs::create_dir_all(&snapshot).unwrap();
    std::fs::create_dir_all(repo.join("refs")).unwrap();
    std::fs::write(repo.join("refs/main"), commit).unwrap();
    std::fs::copy(
        fixture("lerobot_pipeline").join("tokenizer.json"),
        snapshot.join("tokenizer.json"),
    )
    .unwrap();
    root.to_path_buf()
}

#[test]
fn pi05_base_layout_runs_with_the_preprocessors_tokenizer_from_the_hub_cache() {
    let dir = fixture("pi05_base_layout");
    let cache = tempfile::tempdir().unwrap();
    let cache = paligemma_cache(cache.path());
    let image = ["--image", "base_0_rgb=base.png"];
    let (code, stdout, stderr) = infer(
        "pi05_base_layout",
        &dir.join("checkpoint"),
        &image,
        &[("HF_HUB_CACHE", &cache)],
    );
    assert_eq!(code, Some(0), "{stderr}");
    let (_, want) = reference(&dir, "actions");
    let got = actions_of(&stdout);
    let diff = max_diff(&got, &want);
    eprintln!("pi05_base layout: max |vla infer - lerobot| = {diff:e}");
    assert!(diff <= 1e-4, "actions differ from lerobot's by {diff}");

    // --tokenizer as a directory gives the same.
    let tok_dir = fixture("lerobot_pipeline");
    let mut args = image.to_vec();
    args.extend(["--tokenizer", tok_dir.to_str().unwrap()]);
    let (code, stdout, stderr) = infer("pi05_base_layout", &dir.join("checkpoint"), &args, &[]);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(actions_of(&stdout), got);
}

#[test]
fn pi05_base_layout_without_the_tokenizer_cached_says_what_to_do() {
    let dir = fixture("pi05_base_layout");
    let (code, stdout, stderr) = infer(
        "pi05_base_layout",
        &dir.join("checkpoint"),
        &["--image", "base_0_rgb=base.png"],
        &[],
    );
    assert_eq!(code, Some(1), "{stdout}");
    let line = stderr.trim();
    assert_eq!(line.lines().count(), 1, "{stderr}");
    for needed in [
        "google/paligemma-3b-pt-224",
        "huggingface-cli download",
        "--tokenizer",
    ] {
        assert!(line.contains(needed), "`{needed}` missing from: {line}");
    }
}

#[test]
fn openpi_conversion_runs_end_to_end() {
    let dir = fixture("openpi_pipeline");
    let args = [
        "--image",
        "base_0_rgb=base.png",
        "--image",
        "left_wrist_0_rgb=wrist.png",
        "--asset-id",
        "libero",
        "--prompt-format",
        "task-only",
    ];
    let (code, stdout, stderr) = infer("openpi_pipeline", &dir.join("checkpoint"), &args, &[]);
    assert_eq!(code, Some(0), "{stderr}");
    let (_, want) = reference(&dir, "actions");
    let diff = max_diff(&actions_of(&stdout), &want);
    eprintln!("openpi conversion: max |vla infer - openpi| = {diff:e}");
    assert!(diff <= 1e-4, "actions differ from openpi's by {diff}");

    // A prompt format that does not exist is refused before anything loads.
    let (code, _, stderr) = infer(
        "openpi_pipeline",
        &dir.join("checkpoint"),
        &["--prompt-format", "libero"],
        &[],
    );
    assert_eq!(code, Some(2), "clap usage error");
    assert!(stderr.contains("task-only"), "{stderr}");
}

/// A hub that lists the gated repository but refuses its files, as huggingface.co does before
/// the licence is accepted: the one-line error says how to get access, or what to pass instead.
#[test]
fn a_gated_tokenizer_repository_says_how_to_get_access() {
    use std::io::{BufRead, BufReader, Write};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let endpoint = format!("http://{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let mut request_line = String::new();
            let _ = reader.read_line(&mut request_line);
            let mut header = String::new();
            while reader.read_line(&mut header).is_ok_and(|n| n > 2) {
                header.clear();
            }
            let (status, body) = if request_line.contains("/api/models/") {
                (
                    "200 OK",
                    r#"{"sha":"8d2f7bc9c15d71a00c14f9eed7f9f6b6b7c0a7f1","siblings":[{"rfilename":"tokenizer.json"},{"rfilename":"config.json"}]}"#,
                )
            } else {
                (
                    "403 Forbidden",
                    r#"{"error":"Access to model google/paligemma-3b-pt-224 is restricted. You must have access to it and be authenticated to access it. Please log in."}"#,
                )
            };
            let mut stream = stream;
            let _ = write!(
                stream,
                "HTTP/1.1 {status}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            );
        }
    });
    let dir = fixture("pi05_base_layout");
    let cache = tempfile::tempdir().unwrap();
    let out = common::vla_command()
        .arg("infer")
        .arg("--model")
        .arg(dir.join("checkpoint"))
        .args(["--image", "base_0_rgb=base.png", "--prompt", TASK])
        .current_dir(&dir)
        .env_remove("HF_TOKEN")
        .env_remove("HF_HOME")
        .env_remove("HF_HUB_OFFLINE")
        .env("HF_ENDPOINT", &endpoint)
        .env("HF_HUB_CACHE", cache.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let line = stderr.trim();
    assert_eq!(line.lines().count(), 1, "{stderr}");
    for needed in [
        "google/paligemma-3b-pt-224",
        "403",
        "gated",
        "HF_TOKEN",
        "--tokenizer",
    ] {
        assert!(line.contains(needed), "`{needed}` missing from: {line}");
    }
}
