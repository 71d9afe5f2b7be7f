//! The bf16 path (bf16 weights, activations rounded to bf16 at every linear layer, f32 sums)
//! stays within a measured bound of the f32 parity path on the tiny 3-camera fixture.
//!
//! Runs the `vla` binary twice on the same raw inputs and noise, `--precision f32` and
//! `--precision bf16`, and compares the actions.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Measured max |bf16 − f32| on this fixture: 4.2e-3 (max |action| 4.6), vdpbf16ps kernel;
/// the bound leaves room for a different summation order, not for a broken kernel (which
/// moves actions by O(1)).
const BOUND: f32 = 0.1;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_bf16_3cam")
}

fn actions(precision: &str) -> Vec<f32> {
    let dir = fixture();
    let out = Command::new(env!("CARGO_BIN_EXE_vla"))
        .args(["infer", "--model"])
        .arg(dir.join("checkpoint"))
        .arg("--inputs")
        .arg(dir.join("reference.safetensors"))
        .args(["--precision", precision, "--json"])
        .output()
        .expect("run vla");
    assert!(
        out.status.success(),
        "vla infer --precision {precision}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    json["actions"]
        .as_array()
        .expect("actions")
        .iter()
        .flat_map(|row| {
            row.as_array()
                .expect("row")
                .iter()
                .map(|v| v.as_f64().expect("number") as f32)
        })
        .collect()
}

#[test]
fn bf16_actions_stay_close_to_f32() {
    let f32_actions = actions("f32");
    let bf16_actions = actions("bf16");
    assert_eq!(f32_actions.len(), bf16_actions.len());
    assert!(!f32_actions.is_empty());
    let drift = f32_actions
        .iter()
        .zip(&bf16_actions)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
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
