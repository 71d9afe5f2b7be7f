//! What the tests of every crate in the workspace share (feature `test-support`; not part of
//! the API): comparisons that cannot pass by accident, and which kernel levels this CPU has.
//!
//! * [`try_max_abs_diff`] / [`max_abs_diff`] / [`assert_close`] — the largest |got − want|,
//!   failing on a NaN or an infinity on either side and on a length mismatch (a fold with
//!   `f32::max` drops NaN, `max(x, NaN)` is `x`, so an all-NaN output would score 0), and on
//!   two empty slices (nothing was compared);
//! * [`cpu_lacks`] / [`not_run`] — whether this CPU can run a kernel level whatever `VLA_CPU`
//!   says, and the one line a test prints for a level it did not run
//!   (`NOT RUN: <level>: this CPU lacks <flag> (<test>)`), so a level the CPU lacks is never reported
//!   as passed by running another in its place.

use crate::cpu::{cpu_cap, CpuLevel};

/// max |got − want|, both sides widened exactly to f64; an error when the lengths differ,
/// when both are empty, or when a value on either side is NaN or infinite.
pub fn try_max_abs_diff<A: Copy + Into<f64>, B: Copy + Into<f64>>(
    got: &[A],
    want: &[B],
) -> Result<f64, String> {
    if got.len() != want.len() {
        return Err(format!(
            "lengths differ: got {} values, want {}",
            got.len(),
            want.len()
        ));
    }
    if got.is_empty() {
        return Err("nothing to compare: both sides are empty".into());
    }
    let mut max = 0.0f64;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let (g, w): (f64, f64) = (g.into(), w.into());
        if !g.is_finite() {
            return Err(format!("got[{i}] is {g} (want {w})"));
        }
        if !w.is_finite() {
            return Err(format!("want[{i}] is {w} (got {g})"));
        }
        // Both finite: the difference is a number (it may overflow to ∞, which compares).
        let d = (g - w).abs();
        if d > max {
            max = d;
        }
    }
    Ok(max)
}

/// [`try_max_abs_diff`], panicking with `what` and the reason on any of its errors.
#[track_caller]
pub fn max_abs_diff<A: Copy + Into<f64>, B: Copy + Into<f64>>(
    what: &str,
    got: &[A],
    want: &[B],
) -> f64 {
    try_max_abs_diff(got, want).unwrap_or_else(|e| panic!("{what}: {e}"))
}

/// Panics unless every value of `got` is within `bound` of `want` (and [`max_abs_diff`]'s
/// checks pass); returns the largest difference.
#[track_caller]
pub fn assert_close<A: Copy + Into<f64>, B: Copy + Into<f64>>(
    what: &str,
    got: &[A],
    want: &[B],
    bound: f64,
) -> f64 {
    let diff = max_abs_diff(what, got, want);
    assert!(
        diff <= bound,
        "{what}: max |got - want| = {diff:e}, above the bound {bound:e}"
    );
    diff
}

/// max |v|: an error on an empty slice or a value that is NaN or infinite.
pub fn try_max_abs<A: Copy + Into<f64>>(v: &[A]) -> Result<f64, String> {
    let zeros = vec![0.0f64; v.len()];
    try_max_abs_diff(v, &zeros)
}

/// The `VLA_CPU` name of a level (`avx512bf16`, …).
pub fn level_name(level: CpuLevel) -> &'static str {
    match level {
        CpuLevel::Scalar => "scalar",
        CpuLevel::Neon => "neon",
        CpuLevel::Avx2 => "avx2",
        CpuLevel::Avx512 => "avx512",
        CpuLevel::Avx512Bf16 => "avx512bf16",
        CpuLevel::Amx => "amx",
    }
}

/// Every level, lowest first.
pub const LEVELS: [CpuLevel; 6] = [
    CpuLevel::Scalar,
    CpuLevel::Neon,
    CpuLevel::Avx2,
    CpuLevel::Avx512,
    CpuLevel::Avx512Bf16,
    CpuLevel::Amx,
];

/// This architecture's levels, lowest first (on x86-64 `neon` is no level of its own, on
/// aarch64 nothing above it is).
pub fn levels_of_this_arch() -> Vec<CpuLevel> {
    LEVELS
        .into_iter()
        .filter(|&l| {
            if cfg!(target_arch = "aarch64") {
                l <= CpuLevel::Neon
            } else {
                l != CpuLevel::Neon
            }
        })
        .collect()
}

/// Why this CPU cannot run `level`'s kernels, whatever `VLA_CPU` says — `this CPU lacks
/// <flag>` with the flag as `/proc/cpuinfo` spells it — or `None` where it can.
pub fn cpu_lacks(level: CpuLevel) -> Option<String> {
    let missing = |flags: &[(&'static str, bool)]| {
        flags
            .iter()
            .find(|(_, has)| !has)
            .map(|(flag, _)| format!("this CPU lacks {flag}"))
    };
    match level {
        CpuLevel::Scalar => None,
        CpuLevel::Neon => {
            #[cfg(target_arch = "aarch64")]
            return missing(&[("asimd", std::arch::is_aarch64_feature_detected!("neon"))]);
            #[cfg(not(target_arch = "aarch64"))]
            return missing(&[("asimd", false)]);
        }
        #[cfg(target_arch = "x86_64")]
        level => {
            use std::arch::is_x86_feature_detected as has;
            let mut flags = vec![("avx2", has!("avx2")), ("fma", has!("fma"))];
            if level >= CpuLevel::Avx512 {
                flags.extend([
                    ("avx512f", has!("avx512f")),
                    ("avx512bw", has!("avx512bw")),
                    ("avx512vl", has!("avx512vl")),
                    ("avx512dq", has!("avx512dq")),
                ]);
            }
            if level >= CpuLevel::Avx512Bf16 {
                flags.push(("avx512_bf16", has!("avx512bf16")));
            }
            if level >= CpuLevel::Amx {
                // AMX needs no AVX512-BF16; its own flags, then the OS's consent.
                flags.retain(|(f, _)| *f != "avx512_bf16");
                let (bf16, tile) = crate::cpu::amx_flags();
                flags.extend([("amx_bf16", bf16), ("amx_tile", tile)]);
                if let Some(lack) = missing(&flags) {
                    return Some(lack);
                }
                if !crate::cpu::amx_offered() {
                    return Some("the OS does not lend this process AMX tile state".into());
                }
                return None;
            }
            missing(&flags)
        }
        #[cfg(not(target_arch = "x86_64"))]
        _ => missing(&[("avx2", false)]),
    }
}

/// Why `level`'s kernels do not run in this process: the CPU lacks them ([`cpu_lacks`]), or
/// `VLA_CPU` (or `VLA_NO_AMX`) caps the kernels below it; `None` where they run.
pub fn why_not_here(level: CpuLevel) -> Option<String> {
    if let Some(lack) = cpu_lacks(level) {
        return Some(lack);
    }
    match cpu_cap() {
        Ok(cap) if cap < level => Some(format!(
            "VLA_CPU (or VLA_NO_AMX) caps the kernels at {}",
            level_name(cap)
        )),
        _ => None,
    }
}

/// Prints the one line of a level `test` did not run: `NOT RUN: <level>: <why> (<test>)`.
/// Written to the process's stderr itself, not through `eprintln!`, which the test harness
/// captures (and shows only for a failing test): a level that did not run shows in every log.
pub fn not_run(level: CpuLevel, why: &str, test: &str) {
    use std::io::Write;
    let line = format!("NOT RUN: {}: {why} ({test})\n", level_name(level));
    // One write of the whole line, so that parallel tests do not interleave inside it.
    let _ = std::io::stderr().lock().write_all(line.as_bytes());
}

/// Runs the test `name` (its path in this test binary, `module::test`) alone in a child of
/// this test binary with `VLA_CPU=<level>` (the cap is read once per process, so a test for
/// another level than this process's needs a process of its own); panics unless that one
/// test ran there and passed.
#[track_caller]
pub fn run_test_at(level: CpuLevel, name: &str) {
    let exe = std::env::current_exe().expect("the test binary's path");
    let out = std::process::Command::new(exe)
        .args([name, "--exact", "--nocapture", "--test-threads", "1"])
        .env("VLA_CPU", level_name(level))
        .env_remove("VLA_NO_AMX")
        .output()
        .expect("run the test binary");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(
        out.status.success() && stdout.contains("test result: ok. 1 passed"),
        "{name} at VLA_CPU={}: {}\n{stdout}\n{stderr}",
        level_name(level),
        out.status
    );
    eprintln!("{name}: ran and passed at VLA_CPU={}", level_name(level));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A NaN or an infinity on either side, at either end or inside, a length mismatch and
    /// two empty slices all fail; equal finite values compare.
    #[test]
    fn the_comparison_fails_on_nan_infinity_and_length() {
        let ok = [0.25f32, -1.0, 3.5];
        assert_eq!(try_max_abs_diff(&ok, &ok), Ok(0.0));
        assert_eq!(try_max_abs_diff(&ok, &[0.25f64, -1.5, 3.5]), Ok(0.5));
        // A fold with `max` scores an all-NaN output 0: the failure this guards against.
        assert_eq!([f32::NAN].iter().fold(0.0f32, |m, &x| m.max(x)), 0.0);
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            for i in 0..ok.len() {
                let mut with = ok;
                with[i] = bad;
                assert!(try_max_abs_diff(&with, &ok).is_err(), "{bad} at {i} in got");
                assert!(
                    try_max_abs_diff(&ok, &with).is_err(),
                    "{bad} at {i} in want"
                );
                let wide: Vec<f64> = with.iter().map(|&v| v as f64).collect();
                assert!(try_max_abs_diff(&ok, &wide).is_err(), "{bad} at {i} in f64");
            }
        }
        let all_nan = [f32::NAN; 3];
        let err = try_max_abs_diff(&all_nan, &ok).unwrap_err();
        assert!(err.contains("got[0] is NaN"), "{err}");
        let err = try_max_abs_diff(&ok, &[f64::INFINITY, 0.0, 0.0]).unwrap_err();
        assert!(err.contains("want[0] is inf"), "{err}");
        let err = try_max_abs_diff(&ok[..2], &ok).unwrap_err();
        assert!(
            err.contains("lengths differ: got 2 values, want 3"),
            "{err}"
        );
        assert!(try_max_abs_diff(&ok, &[0.5f64, 1.0]).is_err());
        assert!(try_max_abs_diff::<f32, f32>(&[], &[]).is_err());
        assert_eq!(try_max_abs(&[-2.0f32, 1.0]), Ok(2.0));
        assert!(try_max_abs(&[f32::NAN]).is_err());
    }

    #[test]
    #[should_panic(expected = "output: got[1] is NaN")]
    fn max_abs_diff_panics_on_nan_in_the_output() {
        max_abs_diff("output", &[1.0f32, f32::NAN], &[1.0f32, 2.0]);
    }

    #[test]
    #[should_panic(expected = "reference: want[0] is inf")]
    fn max_abs_diff_panics_on_infinity_in_the_reference() {
        max_abs_diff("reference", &[1.0f32], &[f64::INFINITY]);
    }

    #[test]
    #[should_panic(expected = "lengths differ")]
    fn assert_close_panics_on_a_length_mismatch() {
        assert_close("short", &[1.0f32], &[1.0f32, 1.0], 1.0);
    }

    #[test]
    #[should_panic(expected = "above the bound")]
    fn assert_close_panics_above_the_bound() {
        assert_close("far", &[1.0f32, 2.0], &[1.0f32, 2.5], 0.1);
    }

    #[test]
    fn assert_close_returns_the_difference_within_the_bound() {
        assert_eq!(
            assert_close("near", &[1.0f32, 2.0], &[1.0f32, 2.5], 0.5),
            0.5
        );
    }

    /// Every level the dispatch runs here is one the CPU has, and scalar always is.
    #[test]
    fn the_levels_this_cpu_lacks_are_not_the_dispatchs() {
        assert_eq!(cpu_lacks(CpuLevel::Scalar), None);
        let level = crate::cpu::level();
        assert_eq!(cpu_lacks(level), None, "{level:?} runs here");
        for l in levels_of_this_arch() {
            if l <= level {
                assert_eq!(why_not_here(l), None, "{l:?} is at or below {level:?}");
            }
            match cpu_lacks(l) {
                Some(why) => eprintln!("{}: {why}", level_name(l)),
                None => eprintln!("{}: this CPU has it", level_name(l)),
            }
        }
        for l in LEVELS {
            assert_eq!(CpuLevel::parse(level_name(l)), Some(l));
        }
    }
}
