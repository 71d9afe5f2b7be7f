//! The RTC contract of `vla infer` (`--rtc-prefix PREV.npy --rtc-delay D [--rtc-horizon H]
//! [--rtc-schedule S] [--rtc-max-guidance W]`) against lerobot 0.6.1's own outputs
//! (tests/fixtures/rtc, written by tools/reference/make_rtc_fixtures.py), on both input paths:
//! raw inputs (the remainder in the model's space) and frames + prompt + state (the remainder in
//! the robot's units, mapped back with the checkpoint's stats and re-anchored on the new state,
//! as lerobot's RTC runtime does for a relative-action policy).

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use common::{json_actions, max_diff, npy_f32, vla_command};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn tensors(path: &Path) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .filter(|(_, view)| view.dtype() == safetensors::Dtype::F32)
        .map(|(name, view)| {
            let values = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (name, (view.shape().to_vec(), values))
        })
        .collect()
}

fn vla(args: &[&str]) -> (Option<i32>, String, String) {
    let out = vla_command().args(args).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn actions_of(stdout: &str) -> Vec<f32> {
    let json: serde_json::Value = serde_json::from_str(stdout).unwrap();
    json_actions(&json)
        .into_iter()
        .flatten()
        .map(|v| v as f32)
        .collect()
}

/// Raw inputs: the remainder as lerobot got it, in the model's space.
#[test]
fn raw_inputs_with_a_remainder_give_lerobots_actions() {
    let raw = tensors(&fixture("rtc").join("raw.safetensors"));
    let dir = fixture("tiny_f32_1cam");
    let tmp = tempfile::tempdir().unwrap();
    // (case, delay, horizon, schedule, max guidance): a full-width and an action_dim-wide
    // remainder, a short one (horizon clamped to its 2 rows), delay 0, the exp schedule and
    // the guidance caps.
    let cases = [
        ("linear_d3_h5_s4", "3", "5", "linear", "10"),
        ("linear_d3_h5_s4_w7", "3", "5", "linear", "10"),
        ("exp_d3_hdefault_s4_g100", "3", "10", "exp", "100"),
        ("ones_d0_h5_s4", "0", "5", "ones", "10"),
        ("linear_d3_h5_s8", "3", "5", "linear", "10"),
        ("linear_d3_h5_s4_g1", "3", "5", "linear", "1"),
    ];
    for (case, delay, horizon, schedule, guidance) in cases {
        let (shape, prev) = &raw[&format!("{case}.prev_chunk_left_over")];
        let (rows, width) = (shape[shape.len() - 2], shape[shape.len() - 1]);
        let path = tmp.path().join(format!("{case}.npy"));
        std::fs::write(&path, npy_f32(&[rows, width], prev)).unwrap();
        let (code, stdout, stderr) = vla(&[
            "infer",
            "--model",
            dir.join("checkpoint").to_str().unwrap(),
            "--inputs",
            dir.join("reference.safetensors").to_str().unwrap(),
            "--rtc-prefix",
            path.to_str().unwrap(),
            "--rtc-delay",
            delay,
            "--rtc-horizon",
            horizon,
            "--rtc-schedule",
            schedule,
            "--rtc-max-guidance",
            guidance,
            "--json",
        ]);
        assert_eq!(code, Some(0), "{case}: {stderr}");
        let (_, want) = &raw[&format!("{case}.actions")];
        let diff = max_diff(&actions_of(&stdout), want);
        eprintln!("{case}: max |vla infer − lerobot| = {diff:e}");
        assert!(diff <= 1e-4, "{case}: {diff:e}");
    }
}

/// Frames + prompt + state: lerobot's RTC runtime (`RTCInferenceEngine`) re-anchors the
/// robot-unit remainder on the second observation's state, normalises it and cuts it to the
/// execution horizon; `vla infer` gets the same rows in the robot's units.
#[test]
fn the_robot_path_maps_a_robot_unit_remainder_as_lerobots_runtime_does() {
    let pipe = tensors(&fixture("rtc").join("pipeline.safetensors"));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("rtc").join("meta.json")).unwrap())
            .unwrap();
    let prompt = meta["pipeline"]["prompt"].as_str().unwrap();
    let state: Vec<String> = pipe["obs2.state"].1.iter().map(|v| v.to_string()).collect();
    let state = format!("--state={}", state.join(","));
    let tmp = tempfile::tempdir().unwrap();
    let noise = tmp.path().join("noise.npy");
    let (shape, values) = &pipe["chunk2.noise"];
    std::fs::write(&noise, npy_f32(&shape[1..], values)).unwrap();

    let case = "engine_exp_d3_h4_g5";
    let (shape, remainder) = &pipe[&format!("{case}.remainder.robot")];
    let rows = 4; // cut to the execution horizon, as the runtime does
    let width = shape[1];
    let prev = tmp.path().join("prev.npy");
    std::fs::write(&prev, npy_f32(&[rows, width], &remainder[..rows * width])).unwrap();

    let dir = fixture("lerobot_pipeline");
    let rtc_dir = fixture("rtc").join("pipeline");
    let top = format!("top={}", rtc_dir.join("top_2.png").display());
    let front = format!("a_front={}", rtc_dir.join("a_front_2.png").display());
    let (checkpoint, tokenizer) = (dir.join("checkpoint"), dir.join("tokenizer.json"));
    let run = |extra: &[&str]| {
        let mut args = vec![
            "infer",
            "--model",
            checkpoint.to_str().unwrap(),
            "--tokenizer",
            tokenizer.to_str().unwrap(),
            "--image",
            &top,
            "--image",
            &front,
            "--prompt",
            prompt,
            &state,
            "--noise",
            noise.to_str().unwrap(),
            "--json",
        ];
        args.extend_from_slice(extra);
        vla(&args)
    };
    let (code, stdout, stderr) = run(&[
        "--rtc-prefix",
        prev.to_str().unwrap(),
        "--rtc-delay",
        "3",
        "--rtc-horizon",
        "4",
        "--rtc-schedule",
        "exp",
        "--rtc-max-guidance",
        "5",
    ]);
    assert_eq!(code, Some(0), "{stderr}");
    let (_, want) = &pipe[&format!("{case}.chunk2.robot")];
    let got = actions_of(&stdout);
    let diff = max_diff(&got, want);
    eprintln!("{case}: max |vla infer − lerobot| (robot units) = {diff:e}");
    assert!(diff <= 1e-4, "{diff:e}");

    // Without the remainder: lerobot's unguided chunk 2, which RTC moved by more than 1.
    let (code, stdout, stderr) = run(&[]);
    assert_eq!(code, Some(0), "{stderr}");
    let (_, plain) = &pipe[&format!("{case}.chunk2_plain.robot")];
    let plain_diff = max_diff(&actions_of(&stdout), plain);
    assert!(plain_diff <= 1e-4, "{plain_diff:e}");
    assert!(max_diff(&got, plain) > 0.5, "RTC changed nothing");
}

#[test]
fn bad_remainders_are_one_line_errors() {
    let dir = fixture("tiny_f32_1cam");
    let tmp = tempfile::tempdir().unwrap();
    let write = |name: &str, shape: &[usize], values: &[f32]| {
        let path = tmp.path().join(name);
        std::fs::write(&path, npy_f32(shape, values)).unwrap();
        path
    };
    let infer = |prev: &Path, delay: Option<&str>| {
        let mut args = vec![
            "infer".to_string(),
            "--model".into(),
            dir.join("checkpoint").display().to_string(),
            "--inputs".into(),
            dir.join("reference.safetensors").display().to_string(),
            "--rtc-prefix".into(),
            prev.display().to_string(),
        ];
        if let Some(d) = delay {
            args.extend(["--rtc-delay".into(), d.into()]);
        }
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        vla(&refs)
    };
    let cases: [(PathBuf, Option<&str>, &str); 5] = [
        (
            write("long.npy", &[11, 32], &[0.0; 11 * 32]),
            Some("2"),
            "expected 1 to 10 rows (the chunk) of at most 32 actions",
        ),
        (
            write("wide.npy", &[4, 33], &[0.0; 4 * 33]),
            Some("2"),
            "4 × 33",
        ),
        (
            write("nan.npy", &[2, 2], &[0.0, f32::NAN, 0.0, 0.0]),
            Some("2"),
            "non-finite value at row 0, column 1",
        ),
        (
            write("flat.npy", &[6], &[0.0; 6]),
            Some("2"),
            "expected (rows, 32)",
        ),
        (write("ok.npy", &[2, 32], &[0.0; 64]), None, "--rtc-delay"),
    ];
    for (path, delay, expected) in cases {
        let (code, _, stderr) = infer(&path, delay);
        assert_ne!(code, Some(0), "{}", path.display());
        assert!(stderr.contains(expected), "{}: {stderr}", path.display());
        // Our own errors are one line; clap's usage error for the missing delay is clap's.
        if delay.is_some() {
            assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
        }
    }
}
