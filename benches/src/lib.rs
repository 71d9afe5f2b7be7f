//! Shared helpers of the benchmarks: repeated timing with median and spread.
//!
//! The benches take no timing assertions; they print one line per case, `name median min max
//! spread`, and a JSON line per case when `VLA_BENCH_JSON=1`.

pub mod peak;

use std::time::Instant;

/// The GEMM benches' operands for `y (m × n) = x (m × k) · wᵀ`: x, w, w rounded to bf16.
pub fn gemm_operands(m: usize, n: usize, k: usize) -> (Vec<f32>, Vec<f32>, Vec<half::bf16>) {
    // The kernels' own deterministic values, in [-0.5, 0.5).
    let values = |len, seed| vla_kernels::test_values::values(len, seed, 0.5);
    let (x, w) = (values(m * k, 1), values(n * k, 2));
    let wb = w.iter().map(|&v| half::bf16::from_f32(v)).collect();
    (x, w, wb)
}

/// Milliseconds of each of `runs` calls of `f`, after `warmup` discarded ones.
pub fn time_ms(warmup: usize, runs: usize, mut f: impl FnMut()) -> Vec<f64> {
    for _ in 0..warmup {
        f();
    }
    (0..runs)
        .map(|_| {
            let started = Instant::now();
            f();
            started.elapsed().as_secs_f64() * 1e3
        })
        .collect()
}

pub fn median(samples: &[f64]) -> f64 {
    let mut s = samples.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// Prints one case; `extra` is appended (e.g. GFLOP/s).
pub fn report(name: &str, samples: &[f64], extra: &str) {
    let med = median(samples);
    let min = samples.iter().copied().fold(f64::INFINITY, f64::min);
    let max = samples.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let spread = 100.0 * (max - min) / med;
    if std::env::var("VLA_BENCH_JSON").is_ok_and(|v| v == "1") {
        println!(
            "{{\"case\":\"{name}\",\"median_ms\":{med},\"min_ms\":{min},\"max_ms\":{max},\"spread_pct\":{spread},\"samples_ms\":{samples:?}}}"
        );
    } else {
        println!("{name:<44} median {med:>10.3} ms  min {min:>10.3}  max {max:>10.3}  spread {spread:>5.1}%  {extra}");
    }
}

/// Runs from `VLA_BENCH_RUNS`, else `default`.
pub fn runs(default: usize) -> usize {
    std::env::var("VLA_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n| n > 0)
        .unwrap_or(default)
}
