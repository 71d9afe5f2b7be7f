//! Every kernel path this machine has, chosen with `VLA_CPU`, computes the model: the f32
//! parity path stays within the parity tolerance of lerobot's actions on each, the bf16 path
//! within the measured bf16 bound of f32, and `vla bench` names the kernel it ran.

mod common;

use std::path::{Path, PathBuf};

use common::{json_actions, max_diff};

/// Each architecture's own levels (the other's cap to scalar, see `VLA_CPU`).
#[cfg(not(target_arch = "aarch64"))]
const LEVELS: &[&str] = &["scalar", "avx2", "avx512", "avx512bf16", "amx"];
#[cfg(target_arch = "aarch64")]
const LEVELS: &[&str] = &["scalar", "neon"];
/// The parity tests' tolerance on actions.
const PARITY: f32 = 1e-4;
/// As in bf16_drift.rs: room for another summation order, not for a broken kernel.
const BF16_BOUND: f32 = 0.1;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn vla(args: &[&str], level: &str) -> std::process::Output {
    common::vla_command()
        .args(args)
        .env("VLA_CPU", level)
        .env_remove("VLA_NO_AMX")
        .output()
        .expect("run vla")
}

fn json(args: &[&str], level: &str) -> serde_json::Value {
    let out = vla(args, level);
    assert!(
        out.status.success(),
        "VLA_CPU={level} vla {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

fn reference_actions(fixture: &Path) -> Vec<f32> {
    let bytes = std::fs::read(fixture.join("reference.safetensors")).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = file.tensor("actions").unwrap();
    t.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

#[test]
fn every_kernel_level_computes_the_reference() {
    let fixture = repo().join("tests/fixtures/tiny_bf16_3cam");
    let model = fixture.join("checkpoint");
    let inputs = fixture.join("reference.safetensors");
    let want = reference_actions(&fixture);
    for &level in LEVELS {
        let run = |precision: &str| -> Vec<f32> {
            let args = [
                "infer",
                "--model",
                model.to_str().unwrap(),
                "--inputs",
                inputs.to_str().unwrap(),
                "--precision",
                precision,
                "--json",
            ];
            json_actions(&json(&args, level))
                .into_iter()
                .flatten()
                .map(|v| v as f32)
                .collect()
        };
        let (f32_actions, bf16_actions) = (run("f32"), run("bf16"));
        let parity = max_diff(&f32_actions, &want);
        let drift = max_diff(&bf16_actions, &f32_actions);
        eprintln!("VLA_CPU={level}: f32 vs lerobot {parity:.2e}, bf16 vs f32 {drift:.2e}");
        assert!(
            parity <= PARITY,
            "VLA_CPU={level}: f32 actions differ from lerobot's by {parity}"
        );
        assert!(
            drift.is_finite() && drift <= BF16_BOUND,
            "VLA_CPU={level}: bf16 drifts {drift}"
        );
        assert!(
            drift > 0.0,
            "VLA_CPU={level}: bf16 identical to f32, bf16 path not taken?"
        );
    }
}

/// One quick `vla bench` of the tiny f32 fixture at `level`: its JSON and its stderr.
fn bench(level: &str, precision: &str) -> (serde_json::Value, String) {
    let fixture = repo().join("tests/fixtures/tiny_f32_1cam");
    let (model, inputs) = (
        fixture.join("checkpoint"),
        fixture.join("reference.safetensors"),
    );
    let args = [
        "bench",
        "--model",
        model.to_str().unwrap(),
        "--inputs",
        inputs.to_str().unwrap(),
        "--runs",
        "1",
        "--warmup",
        "0",
        "--no-warm-load",
        "--precision",
        precision,
        "--json",
    ];
    let out = vla(&args, level);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        out.status.success(),
        "VLA_CPU={level} vla {args:?}: {stderr}"
    );
    (
        serde_json::from_slice(&out.stdout).expect("JSON on stdout"),
        stderr,
    )
}

/// Whether /proc/cpuinfo lists every one of these flags.
fn cpu_has(flags: &[&str]) -> bool {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    flags
        .iter()
        .all(|flag| cpuinfo.split_whitespace().any(|f| f == *flag))
}

#[test]
fn bench_names_the_capped_kernel() {
    let kernel = |level: &str, precision: &str| -> String {
        bench(level, precision).0["kernel"]
            .as_str()
            .unwrap()
            .to_string()
    };
    let many_rows = |level: &str, precision: &str| -> String {
        bench(level, precision).0["many_rows_kernel"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_eq!(kernel("scalar", "f32"), "scalar-f32");
    assert_eq!(kernel("scalar", "bf16"), "scalar-bf16");
    // Below AVX2 (NEON included) the many-row products stay on the gemm crate (which follows
    // the CPU).
    let crate_levels: &[&str] = if cfg!(target_arch = "aarch64") {
        &["scalar", "neon"]
    } else {
        &["scalar"]
    };
    for &level in crate_levels {
        assert_eq!(many_rows(level, "f32"), "gemm-crate-packed-f32");
        assert_eq!(
            many_rows(level, "bf16"),
            "gemm-crate-packed-f32-bf16-widened-blocks"
        );
    }
    if cfg!(target_arch = "x86_64") {
        // The other architecture's level allows no more than scalar.
        assert_eq!(kernel("neon", "f32"), "scalar-f32");
        if cpu_has(&["avx2", "fma"]) {
            assert_eq!(kernel("avx2", "f32"), "avx2-fma");
            assert_eq!(kernel("avx2", "bf16"), "avx2-fma-bf16-widened");
            assert_eq!(many_rows("avx2", "f32"), "packed-avx2-fma");
            assert_eq!(
                many_rows("avx2", "bf16"),
                "packed-avx2-fma-bf16-widened-in-packing"
            );
            // The tiny fixture's 10 actions are too few rows for the packed GEMM.
            assert_eq!(
                bench("avx2", "bf16").0["action_expert_kernel"],
                "avx2-fma-bf16-widened"
            );
        }
    }
    if cfg!(target_arch = "aarch64") {
        assert_eq!(kernel("neon", "f32"), "neon-fma");
        assert_eq!(kernel("neon", "bf16"), "neon-fma-bf16-widened");
        // Every level above neon is neon here.
        assert_eq!(kernel("avx2", "f32"), "neon-fma");
    }
    if cpu_has(&["avx512f", "avx512bw", "avx512vl", "avx512dq"]) {
        assert_eq!(kernel("avx512", "f32"), "avx512f-fma");
        assert_eq!(kernel("avx512", "bf16"), "avx512f-fma-bf16-widened");
        if cpu_has(&["avx512_bf16"]) {
            assert_eq!(kernel("avx512bf16", "bf16"), "avx512bf16-vdpbf16ps");
        }
    }
}

/// `--precision bf16` on the scalar kernel (measured slower than f32) warns once, in one line;
/// `--precision auto` runs f32 there and bf16 where a bf16 kernel keeps up (AVX2 and above).
#[test]
fn bf16_on_the_scalar_kernel_warns_and_auto_picks_per_level() {
    let precision = |level: &str, asked: &str| -> String {
        bench(level, asked).0["precision"]
            .as_str()
            .unwrap()
            .to_string()
    };
    let (_, stderr) = bench("scalar", "bf16");
    let warnings: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("warning:"))
        .collect();
    assert_eq!(warnings.len(), 1, "{stderr}");
    assert!(warnings[0].contains("scalar kernel"), "{stderr}");
    assert_eq!(precision("scalar", "auto"), "f32");
    if cfg!(target_arch = "x86_64") && cpu_has(&["avx2", "fma"]) {
        let (json, stderr) = bench("avx2", "bf16");
        assert_eq!(json["precision"], "bf16");
        assert!(!stderr.contains("warning:"), "{stderr}");
        assert_eq!(precision("avx2", "auto"), "bf16");
    }
    if cfg!(target_arch = "aarch64") {
        // NEON's bf16 against its f32 is unmeasured at full size: auto keeps f32, and an
        // explicit bf16 is taken without a warning.
        let (json, stderr) = bench("neon", "bf16");
        assert_eq!(json["precision"], "bf16");
        assert!(!stderr.contains("warning:"), "{stderr}");
        assert_eq!(precision("neon", "auto"), "f32");
    }
    if cfg!(target_arch = "x86_64") && cpu_has(&["avx512f"]) {
        let (_, stderr) = bench("avx512", "bf16");
        assert!(!stderr.contains("warning:"), "{stderr}");
        assert_eq!(precision("avx512", "auto"), "bf16");
    }
}

#[test]
fn a_mistyped_cap_is_a_one_line_error() {
    let out = vla(&["horizon", "--attention", "nothing.npy"], "avx-512");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("VLA_CPU=avx-512")
            && stderr.contains("scalar, neon, avx2, avx512, avx512bf16, amx"),
        "{stderr}"
    );
}
