//! The linear layers' GEMM at π0.5's shapes: our f32 dot-product kernels (every vector level
//! this machine has: AVX-512F, AVX2 + FMA, NEON), the `gemm` crate's packed f32 kernel called
//! directly, our bf16 kernels (widened on each of those levels, AVX512-BF16, AMX — AMX also
//! with the weights repacked once, as the action expert runs) and candle's matmul (the
//! previous path), same inputs, one process. `VLA_CPU` caps the levels as everywhere.
//!
//!     CARGO_TARGET_DIR=/work/targets/perf cargo bench -p vla-benches --bench matmul
//!
//! `VLA_BENCH_SHAPES=prefix|expert|all` picks the shapes (default all), `VLA_BENCH_RUNS` the runs.
//! First it measures this machine's f32 FMA peak and clock ([`vla_benches::peak`]); every rate
//! is then also given as a percentage of the measured peak, in the same process.

use candle_core::{DType, Device, Tensor};
use vla_benches::{gemm_operands, report, runs, time_ms};
use vla_kernels::matmul;
use vla_kernels::Backend;

fn main() {
    let which = std::env::var("VLA_BENCH_SHAPES").unwrap_or_else(|_| "all".into());
    // (label, m = tokens, n = out, k = in)
    let mut shapes: Vec<(&str, usize, usize, usize)> = Vec::new();
    if which == "all" || which == "prefix" {
        shapes.extend([
            ("gemma2b q_proj (prefix 552 tok)", 552, 2048, 2048),
            ("gemma2b gate_proj (prefix)", 552, 16384, 2048),
            ("gemma2b down_proj (prefix)", 552, 2048, 16384),
            ("siglip fc1 (2 images)", 512, 4304, 1152),
            ("siglip fc2 (2 images)", 512, 1152, 4304),
        ]);
    }
    if which == "all" || which == "expert" {
        shapes.extend([
            ("gemma300m gate_proj (50 actions)", 50, 4096, 1024),
            ("gemma300m down_proj (50 actions)", 50, 1024, 4096),
            ("adarms dense (1 row)", 1, 3072, 1024),
        ]);
    }
    let n_runs = runs(5);
    println!(
        "threads {} · f32 kernel {:?} · bf16 kernel {:?}",
        vla_kernels::dispatch::threads(),
        Backend::detect_f32(),
        Backend::detect_bf16()
    );
    let peak = vla_benches::peak::measure();
    println!(
        "FMA peak: {:.1} GFLOP/s measured ({}-lane FMA loop, {} threads) · clock {:.2} GHz \
         (dependent adds) → {:.1} GFLOP/s at 2 FMA ports per core",
        peak.fma_gflops,
        peak.lanes,
        peak.threads,
        peak.clock_ghz,
        peak.theoretical_gflops()
    );
    for (label, m, n, k) in shapes {
        let (x, w, wb) = gemm_operands(m, n, k);
        let mut y = vec![0.0f32; m * n];
        let gflop = 2.0 * (m * n * k) as f64 / 1e9;
        let rate = |s: &[f64]| {
            let gflops = gflop / (vla_benches::median(s) / 1e3);
            format!(
                "{gflops:.1} GFLOP/s ({:.0} % of peak)",
                100.0 * gflops / peak.fma_gflops
            )
        };

        let xt = Tensor::from_vec(x.clone(), (m, k), &Device::Cpu).unwrap();
        let wt = Tensor::from_vec(w.clone(), (n, k), &Device::Cpu).unwrap();
        let wt_t = wt.t().unwrap();
        let s = time_ms(1, n_runs, || {
            let _ = xt.matmul(&wt_t).unwrap();
        });
        report(&format!("{label} candle f32"), &s, &rate(&s));
        for vector in Backend::available_f32()
            .into_iter()
            .filter(|b| *b != Backend::Scalar)
        {
            let s = time_ms(1, n_runs, || {
                matmul::matmul_f32_with(vector, &x, &w, None, &mut y, m, n, k)
            });
            report(&format!("{label} ours f32 {vector:?}"), &s, &rate(&s));
        }
        let s = time_ms(1, n_runs, || {
            matmul::matmul_f32_packed(&x, &w, None, &mut y, m, n, k)
        });
        report(
            &format!("{label} ours f32 packed (gemm crate)"),
            &s,
            &rate(&s),
        );
        // Every vector bf16 kernel this machine has (the widened ones for CPUs without
        // AVX512-BF16, vdpbf16ps where it exists), beside the f32 kernels above.
        for vector in Backend::available_bf16()
            .into_iter()
            .filter(|b| !matches!(b, Backend::Scalar | Backend::Amx))
        {
            let s = time_ms(1, n_runs, || {
                matmul::matmul_bf16_with(vector, &x, &wb, None, &mut y, m, n, k)
            });
            report(&format!("{label} ours bf16 {vector:?}"), &s, &rate(&s));
        }
        let s = time_ms(1, n_runs, || {
            matmul::bf16_packed_into(
                &x,
                &wb,
                None,
                vla_kernels::Output::from(&mut y[..]),
                m,
                n,
                k,
            )
        });
        report(
            &format!("{label} ours bf16 widened, packed (gemm crate)"),
            &s,
            &rate(&s),
        );
        if Backend::detect_bf16() == Backend::Amx {
            let s = time_ms(1, n_runs, || {
                matmul::matmul_bf16_with(Backend::Amx, &x, &wb, None, &mut y, m, n, k)
            });
            report(&format!("{label} ours bf16 Amx"), &s, &rate(&s));
            let packed = matmul::AmxWeights::new(&wb, n, k).expect("AMX weights");
            let s = time_ms(1, n_runs, || {
                matmul::matmul_bf16_prepacked(&x, &wb, &packed, None, &mut y, m, n, k)
            });
            report(&format!("{label} ours bf16 Amx prepacked"), &s, &rate(&s));
        }
        if m * n * k <= 50 * 4096 * 1024 {
            // candle's bf16 matmul widens both operands to f32 on every call.
            let xb = xt.to_dtype(DType::BF16).unwrap();
            let wbt = wt.to_dtype(DType::BF16).unwrap();
            let wbt_t = wbt.t().unwrap();
            let s = time_ms(1, n_runs, || {
                let _ = xb.matmul(&wbt_t).unwrap();
            });
            report(&format!("{label} candle bf16"), &s, &rate(&s));
        }
    }
}
