//! The bf16 path (bf16 weights, activations rounded to bf16 at every linear layer, f32 sums)
//! stays within a measured bound of the f32 parity path on the tiny 3-camera fixture.
//!
//! Runs the `vla` binary on the same raw inputs and noise, `--precision f32` and
//! `--precision bf16`, and compares the actions; on the demo checkpoint also the two bf16
//! kernels (AMX tiles and the vector kernel, `VLA_NO_AMX=1`) with each other where the CPU has
//! AMX — where it lacks it the comparison would be a kernel against itself, so it prints
//! `NOT RUN: amx: …` instead. `vla bench --json` (on the tiny fixture, same environment) names
//! the kernel each run took. The runs inherit `VLA_CPU`: run with `VLA_CPU=avx2` etc. to
//! measure another level.

mod common;

use std::path::{Path, PathBuf};

use common::{json_actions, max_diff};
use vla_kernels::cpu::CpuLevel;
use vla_kernels::dispatch::{kernel_name_for, Backend};
use vla_kernels::test_support::{not_run, try_max_abs, why_not_here};

/// max |bf16 − f32| on this fixture, measured 2026-12-21 on an AMD EPYC Zen 4 (family 25
/// model 17; AVX-512F, AVX512-BF16, no AMX) at each level: VLA_CPU=scalar 4.60e-3, avx2
/// 4.60e-3, avx512 4.15e-3, avx512bf16 (the default there) 4.15e-3 (max |action| 4.6; the
/// fixture is too small for AMX tiles). About 3 × the largest: room for a different summation
/// order, not for a broken kernel (which moves actions by O(1)).
const BOUND: f32 = 0.014;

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

/// The bf16 kernels `vla bench --json` names on the tiny fixture with `env` set: the dot
/// tiles' (`kernel`) and the many rows' (`many_rows_kernel`).
fn bf16_kernels(env: &[(&str, &str)]) -> (String, String) {
    let dir = fixture();
    let (checkpoint, inputs) = (dir.join("checkpoint"), dir.join("reference.safetensors"));
    let out = common::vla_command()
        .args(["bench", "--model", checkpoint.to_str().unwrap()])
        .args(["--inputs", inputs.to_str().unwrap()])
        .args(["--runs", "1", "--warmup", "0", "--no-warm-load"])
        .args(["--precision", "bf16", "--json"])
        .envs(env.iter().copied())
        .output()
        .expect("run vla bench");
    assert!(
        out.status.success(),
        "vla bench: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let name = |key: &str| json[key].as_str().expect("a kernel name").to_string();
    (name("kernel"), name("many_rows_kernel"))
}

#[test]
fn bf16_actions_stay_close_to_f32() {
    let f32_actions = actions("f32");
    let bf16_actions = actions("bf16");
    let drift = max_diff(&f32_actions, &bf16_actions);
    let scale = try_max_abs(&f32_actions).expect("finite f32 actions");
    let (kernel, many_rows) = bf16_kernels(&[]);
    eprintln!(
        "bf16 drift: max |Δ| = {drift:.3e} (max |action| {scale:.3}; kernels {kernel}, many \
         rows {many_rows})"
    );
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
/// (16 × 16 images, 10 actions) never reaches.
///
/// Measured 2026-12-21 on an AMD EPYC Zen 4 (family 25 model 17; AVX-512F, AVX512-BF16, no
/// AMX), |bf16 − f32| of the vector kernel: VLA_CPU=scalar 7.30e-3, avx2 7.07e-3, avx512
/// 7.82e-3, avx512bf16 (the default there) 7.20e-3 (max |action| 2.9). Earlier, on a machine
/// with AMX (undated): |bf16(AMX) − f32| 8.1e-3, |bf16(vdpbf16ps) − f32| 7.6e-3,
/// |AMX − vdpbf16ps| 2.3e-3. The bound is about 3 × the largest drift (AMX's 8.1e-3); AMX
/// against the vector kernel is held to it as well.
#[test]
fn demo_bf16_kernels_agree_and_stay_close_to_f32() {
    const TEST: &str = "demo_bf16_kernels_agree_and_stay_close_to_f32";
    const DEMO_BOUND: f32 = 0.025;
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
    let no_amx = [("VLA_NO_AMX", "1")];
    // The vector kernel is the one `VLA_NO_AMX` leaves (within this process's `VLA_CPU`).
    let (vector_kernel, _) = bf16_kernels(&no_amx);
    assert_eq!(
        vector_kernel,
        kernel_name_for(Backend::detect_bf16_vector(), true)
    );
    let vector = run("bf16", &no_amx);
    let drift_vector = max_diff(&f32_actions, &vector);
    eprintln!("demo bf16 drift ({vector_kernel}): {drift_vector:.3e}");
    assert!(
        drift_vector <= DEMO_BOUND,
        "{vector_kernel}: max |Δ| {drift_vector} from f32 (bound {DEMO_BOUND})"
    );
    assert!(
        drift_vector > 0.0,
        "bf16 and f32 demo actions are identical"
    );
    // AMX against the vector kernel, where this CPU (and `VLA_CPU`) has AMX; else the default
    // run would be the vector kernel again, compared with itself.
    if let Some(why) = why_not_here(CpuLevel::Amx) {
        not_run(CpuLevel::Amx, &why, TEST);
        let (kernel, many_rows) = bf16_kernels(&[]);
        assert_ne!(many_rows, "amx-bf16-tdpbf16ps", "AMX ran: {why}?");
        assert_eq!(
            kernel, vector_kernel,
            "without AMX the default is the vector kernel"
        );
        return;
    }
    let (kernel, many_rows) = bf16_kernels(&[]);
    assert_eq!(
        (kernel.as_str(), many_rows.as_str()),
        ("amx-bf16-tdpbf16ps", "amx-bf16-tdpbf16ps")
    );
    let amx = run("bf16", &[]);
    let (drift, kernels) = (max_diff(&f32_actions, &amx), max_diff(&amx, &vector));
    eprintln!("demo bf16 drift (AMX): {drift:.3e}, AMX vs {vector_kernel}: {kernels:.3e}");
    for (what, d) in [("AMX bf16", drift), ("AMX vs vector", kernels)] {
        assert!(d <= DEMO_BOUND, "{what}: max |Δ| {d} (bound {DEMO_BOUND})");
    }
    // A different summation order cannot give bit-identical actions over 50 × 7 outputs.
    assert!(
        kernels > 0.0,
        "AMX and vector bf16 runs are identical: AMX not taken?"
    );
}
