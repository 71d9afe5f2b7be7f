//! The bf16 path (bf16 weights, activations rounded to bf16 at every linear layer, f32 sums)
//! stays within a measured bound of the f32 parity path on the tiny 3-camera fixture.
//!
//! Runs the `vla` binary on the same raw inputs and noise, `--precision f32` and
//! `--precision bf16`, and compares the actions; on the demo checkpoint also the two bf16
//! kernels (AMX tiles and AVX512-BF16 dot products, `VLA_NO_AMX=1`) with each other.

mod common;

use std::path::{Path, PathBuf};

use common::{json_actions, max_diff};

/// Measured max |bf16 − f32| on this fixture: 4.2e-3 (max |action| 4.6; vdpbf16ps kernel —
/// the fixture is too small for AMX tiles);
/// the bound leaves room for a different summation order, not for a broken kernel (which
/// moves actions by O(1)).
const BOUND: f32 = 0.1;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_bf16_3cam")
}

/// The actions of `vla infer ARGS --json`, with `env` set.
fn run_actions(args: &[&str], env: &[(&str, &str)]) -> Vec<f32> {
    let out = common::vla_command()
        .args(args)
        .arg("--json")
        .envs(env.iter().copied())
        .output()
        .expect("run vla");
    assert!(
        out.status.success(),
        "vla {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    json_actions(&json)
        .into_iter()
        .flatten()
        .map(|v| v as f32)
        .collect()
}

fn actions(precision: &str) -> Vec<f32> {
    let dir = fixture();
    let checkpoint = dir.join("checkpoint");
    let inputs = dir.join("reference.safetensors");
    run_actions(
        &[
            "infer",
            "--model",
            checkpoint.to_str().unwrap(),
            "--inputs",
            inputs.to_str().unwrap(),
            "--precision",
            precision,
        ],
        &[],
    )
}

#[test]
fn bf16_actions_stay_close_to_f32() {
    let f32_actions = actions("f32");
    let bf16_actions = actions("bf16");
    let drift = max_diff(&f32_actions, &bf16_actions);
    let scale = f32_actions.iter().map(|a| a.abs()).fold(0.0f32, f32::max);
    eprintln!("bf16 drift: max |Δ| = {drift:.3e} (max |action| {scale:.3})");
    assert!(drift.is_finite(), "bf16 actions are not finite");
    assert!(
        drift <= BOUND,
        "bf16 drifts {drift} from f32 (bound {BOUND})"
    );
    // bf16 must actually differ a little: identical output would mean the bf16 path is not taken.
    assert!(
        drift > 0.0,
        "bf16 and f32 actions are identical: is --precision bf16 ignored?"
    );
}

/// The demo checkpoint at 224 × 224 (256 patches) and a 50-action chunk: enough rows for the
/// AMX kernel (≥ 16) in the vision tower, the prefix and the expert, which the tiny fixture
/// (16 × 16 images, 10 actions) never reaches. Measured on this machine: |bf16(AMX) − f32|
/// 8.1e-3, |bf16(vdpbf16ps) − f32| 7.6e-3, |AMX − vdpbf16ps| 2.3e-3 (max |action| 2.9).
#[test]
fn demo_bf16_kernels_agree_and_stay_close_to_f32() {
    const DEMO_BOUND: f32 = 0.05;
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../weights/demo");
    let image = demo.join("example.png");
    let run = |precision: &str, env: &[(&str, &str)]| {
        run_actions(
            &[
                "infer",
                "--model",
                demo.to_str().unwrap(),
                "--image",
                image.to_str().unwrap(),
                "--prompt",
                "pick up the red block",
                "--state",
                "0,0,0,0,0,0,0,0",
                "--precision",
                precision,
            ],
            env,
        )
    };
    let f32_actions = run("f32", &[]);
    let best = run("bf16", &[]);
    let vector = run("bf16", &[("VLA_NO_AMX", "1")]);
    let (drift, drift_vector, kernels) = (
        max_diff(&f32_actions, &best),
        max_diff(&f32_actions, &vector),
        max_diff(&best, &vector),
    );
    eprintln!("demo bf16 drift: {drift:.3e} (vector kernel {drift_vector:.3e}), AMX vs vector {kernels:.3e}");
    for (what, d) in [
        ("bf16", drift),
        ("bf16 without AMX", drift_vector),
        ("AMX vs vector", kernels),
    ] {
        assert!(
            d.is_finite() && d <= DEMO_BOUND,
            "{what}: max |Δ| {d} (bound {DEMO_BOUND})"
        );
    }
    assert!(drift > 0.0, "bf16 and f32 demo actions are identical");
    // Where the CPU has AMX, the default run must have used it: a different summation order
    // cannot give bit-identical actions over 50 × 7 outputs.
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    if cpuinfo.contains(" amx_bf16")
        && cpuinfo.contains(" amx_tile")
        && std::env::var_os("VLA_NO_AMX").is_none()
    {
        assert!(
            kernels > 0.0,
            "AMX and vector bf16 runs are identical: AMX not taken?"
        );
    }
}
