//! Every kernel path this machine has, chosen with `VLA_CPU`, computes the model: the f32
//! parity path stays within the parity tolerance of lerobot's actions on each, the bf16 path
//! within the measured bf16 bound of f32, and `vla bench` names the kernel it ran — the level's
//! own, never a lower one in its place. A level this CPU lacks prints
//! `NOT RUN: <level>: this CPU lacks <flag> (<test>)` and counts as no pass of it.

mod common;

use std::path::{Path, PathBuf};

use common::{json_actions, max_diff};
use vla_kernels::cpu::CpuLevel;
use vla_kernels::dispatch::{kernel_name_for, Backend};
use vla_kernels::test_support::{cpu_lacks, level_name, levels_of_this_arch, not_run};

/// The parity tests' tolerance on actions.
const PARITY: f32 = 1e-4;
/// max |bf16 − f32| on tiny_bf16_3cam at every level, measured 2026-12-21 on an AMD EPYC Zen 4
/// (family 25 model 17; AVX-512F, AVX512-BF16, no AMX): scalar 4.60e-3, avx2 4.60e-3, avx512
/// 4.15e-3, avx512bf16 4.15e-3 (max |action| 4.6; as in bf16_drift.rs). About 3 × the largest:
/// room for another summation order (NEON's lanes, AMX's tiles: neither measured here), not
/// for a broken kernel (which moves actions by O(1)).
const BF16_BOUND: f32 = 0.014;

/// The kernel `vla bench` names as `kernel` at `level` for f32 or bf16 weights (the bf16 one
/// tells every level apart).
fn kernel_of(level: CpuLevel, bf16_weights: bool) -> &'static str {
    let backend = match level {
        CpuLevel::Scalar => Backend::Scalar,
        CpuLevel::Neon => Backend::Neon,
        CpuLevel::Avx2 => Backend::Avx2,
        CpuLevel::Avx512 => Backend::Avx512,
        CpuLevel::Avx512Bf16 if bf16_weights => Backend::Avx512Bf16,
        CpuLevel::Amx if bf16_weights => Backend::Amx,
        CpuLevel::Avx512Bf16 | CpuLevel::Amx => Backend::Avx512,
    };
    kernel_name_for(backend, bf16_weights)
}

/// The levels of this architecture this CPU has, lowest first; the others each print their
/// `NOT RUN` line for `test`.
fn levels_here(test: &str) -> Vec<CpuLevel> {
    levels_of_this_arch()
        .into_iter()
        .filter(|&level| match cpu_lacks(level) {
            Some(why) => {
                not_run(level, &why, test);
                false
            }
            None => true,
        })
        .collect()
}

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
    const TEST: &str = "every_kernel_level_computes_the_reference";
    let fixture = repo().join("tests/fixtures/tiny_bf16_3cam");
    let model = fixture.join("checkpoint");
    let inputs = fixture.join("reference.safetensors");
    let want = reference_actions(&fixture);
    let here = levels_here(TEST);
    // The level whose kernel each run named, in the order asked.
    let mut ran = Vec::new();
    let mut drifts = Vec::new();
    for &level in &here {
        let name = level_name(level);
        // The kernels this level runs, as `vla bench` names them: asking for a level must run
        // its own kernels, not the next one down.
        let kernel = |precision: &str| -> String {
            bench_of(&fixture, name, precision).0["kernel"]
                .as_str()
                .unwrap()
                .to_string()
        };
        let (f32_kernel, bf16_kernel) = (kernel("f32"), kernel("bf16"));
        assert_eq!(f32_kernel, kernel_of(level, false), "VLA_CPU={name}: f32");
        let named = levels_of_this_arch()
            .into_iter()
            .find(|&l| kernel_of(l, true) == bf16_kernel)
            .unwrap_or_else(|| panic!("VLA_CPU={name}: no level runs {bf16_kernel}"));
        ran.push(named);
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
            json_actions(&json(&args, name))
                .into_iter()
                .flatten()
                .map(|v| v as f32)
                .collect()
        };
        let (f32_actions, bf16_actions) = (run("f32"), run("bf16"));
        let parity = max_diff(&f32_actions, &want);
        let drift = max_diff(&bf16_actions, &f32_actions);
        eprintln!(
            "VLA_CPU={name} ({f32_kernel}, {bf16_kernel}): f32 vs lerobot {parity:.2e}, \
             bf16 vs f32 {drift:.2e}"
        );
        drifts.push((name, drift));
        assert!(
            parity <= PARITY,
            "VLA_CPU={name}: f32 actions differ from lerobot's by {parity}"
        );
        assert!(
            drift <= BF16_BOUND,
            "VLA_CPU={name}: bf16 drifts {drift} (bound {BF16_BOUND})"
        );
        assert!(
            drift > 0.0,
            "VLA_CPU={name}: bf16 identical to f32, bf16 path not taken?"
        );
    }
    // Every level this CPU has ran as itself (none replaced by another), and only those.
    assert_eq!(ran, here, "the levels whose kernels ran");
    let names: Vec<&str> = ran.iter().map(|&l| level_name(l)).collect();
    eprintln!("{TEST}: ran {names:?}; bf16 drifts {drifts:?}");
}

/// One quick `vla bench` of the tiny f32 fixture at `level`: its JSON and its stderr.
fn bench(level: &str, precision: &str) -> (serde_json::Value, String) {
    bench_of(
        &repo().join("tests/fixtures/tiny_f32_1cam"),
        level,
        precision,
    )
}

/// One quick `vla bench` of a fixture at `level`: its JSON and its stderr.
fn bench_of(fixture: &Path, level: &str, precision: &str) -> (serde_json::Value, String) {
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

/// Whether this CPU has `level`; if not, prints its `NOT RUN` line for `test`.
fn has(level: CpuLevel, test: &str) -> bool {
    match cpu_lacks(level) {
        Some(why) => {
            not_run(level, &why, test);
            false
        }
        None => true,
    }
}

#[test]
fn bench_names_the_capped_kernel() {
    const TEST: &str = "bench_names_the_capped_kernel";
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
        if has(CpuLevel::Avx2, TEST) {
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
        if has(CpuLevel::Avx512, TEST) {
            assert_eq!(kernel("avx512", "f32"), "avx512f-fma");
            assert_eq!(kernel("avx512", "bf16"), "avx512f-fma-bf16-widened");
            assert_eq!(many_rows("avx512", "f32"), "gemm-crate-packed-f32");
        }
        if has(CpuLevel::Avx512Bf16, TEST) {
            assert_eq!(kernel("avx512bf16", "f32"), "avx512f-fma");
            assert_eq!(kernel("avx512bf16", "bf16"), "avx512bf16-vdpbf16ps");
            assert_eq!(
                many_rows("avx512bf16", "bf16"),
                "gemm-crate-packed-f32-bf16-widened-blocks"
            );
        }
        if has(CpuLevel::Amx, TEST) {
            assert_eq!(kernel("amx", "bf16"), "amx-bf16-tdpbf16ps");
            assert_eq!(many_rows("amx", "bf16"), "amx-bf16-tdpbf16ps");
            // The tiny fixture's 10 actions are too few rows for tiles.
            assert_eq!(
                bench("amx", "bf16").0["action_expert_kernel"],
                "avx512bf16-vdpbf16ps"
            );
        }
    }
    if cfg!(target_arch = "aarch64") {
        assert_eq!(kernel("neon", "f32"), "neon-fma");
        assert_eq!(kernel("neon", "bf16"), "neon-fma-bf16-widened");
        // Every level above neon is neon here.
        assert_eq!(kernel("avx2", "f32"), "neon-fma");
    }
}

/// `--precision bf16` on the scalar kernel (measured slower than f32) warns once, in one line;
/// `--precision auto` runs f32 there and bf16 where a bf16 kernel keeps up (AVX2 and above).
#[test]
fn bf16_on_the_scalar_kernel_warns_and_auto_picks_per_level() {
    const TEST: &str = "bf16_on_the_scalar_kernel_warns_and_auto_picks_per_level";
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
    if cfg!(target_arch = "aarch64") {
        // NEON's bf16 against its f32 is unmeasured at full size: auto keeps f32, and an
        // explicit bf16 is taken without a warning.
        let (json, stderr) = bench("neon", "bf16");
        assert_eq!(json["precision"], "bf16");
        assert!(!stderr.contains("warning:"), "{stderr}");
        assert_eq!(precision("neon", "auto"), "f32");
    } else {
        for level in [
            CpuLevel::Avx2,
            CpuLevel::Avx512,
            CpuLevel::Avx512Bf16,
            CpuLevel::Amx,
        ] {
            if !has(level, TEST) {
                continue;
            }
            let name = level_name(level);
            let (json, stderr) = bench(name, "bf16");
            assert_eq!(json["precision"], "bf16", "VLA_CPU={name}");
            assert_eq!(json["kernel"], kernel_of(level, true), "VLA_CPU={name}");
            assert!(!stderr.contains("warning:"), "VLA_CPU={name}: {stderr}");
            assert_eq!(precision(name, "auto"), "bf16", "VLA_CPU={name}");
        }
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
