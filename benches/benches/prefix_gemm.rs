//! Many-row GEMM (the prefix's and the vision tower's linear layers) on the packed
//! implementations, f32 and bf16 weights: the `gemm` crate (bf16 widened into a buffer block
//! by block first), faer (f32) and, on x86-64 with AVX2, ours (bf16 widened while packed).
//! Every one is first checked against the crate's product; then calls alternate between them
//! so that drift on a shared machine hits all of them.
//!
//!     cargo bench -p vla-benches --bench prefix_gemm      # VLA_BENCH_RUNS (default 5)
//!
//! `VLA_BENCH_SHAPES=expert` (or `all`) times the action expert's 50-row shapes instead (or
//! too), beside the dot-product tiles the linear layers run there; `VLA_BENCH_SHAPES=M,N,K`
//! times that one shape.

use vla_benches::{gemm_operands, median, runs};
use vla_kernels::test_support::{assert_close, try_max_abs};
use vla_kernels::{matmul, Backend, Output};

type Case<'a> = (&'static str, Box<dyn FnMut(&mut [f32]) + 'a>);

fn main() {
    let shapes = [
        ("gemma2b q_proj (prefix 552 tok)", 552, 2048, 2048),
        ("gemma2b k_proj (prefix)", 552, 256, 2048),
        ("gemma2b gate_proj (prefix)", 552, 16384, 2048),
        ("gemma2b down_proj (prefix)", 552, 2048, 16384),
        ("siglip fc1 (3 images)", 768, 4304, 1152),
        ("siglip fc2 (3 images)", 768, 1152, 4304),
    ];
    let expert = [
        ("gemma300m gate_proj (50 actions)", 50, 4096, 1024),
        ("gemma300m down_proj (50 actions)", 50, 1024, 4096),
        ("gemma300m q_proj (50 actions)", 50, 2048, 1024),
    ];
    let shapes: Vec<_> = match std::env::var("VLA_BENCH_SHAPES").as_deref() {
        Ok("expert") => expert.to_vec(),
        Ok("all") => shapes.iter().chain(&expert).copied().collect(),
        Ok(custom) if custom.contains(',') => {
            let d: Vec<usize> = custom.split(',').filter_map(|v| v.parse().ok()).collect();
            let [m, n, k] = d[..] else {
                eprintln!("VLA_BENCH_SHAPES={custom}: give one shape as M,N,K (three numbers)");
                std::process::exit(2);
            };
            vec![("custom", m, n, k)]
        }
        _ => shapes.to_vec(),
    };
    let n_runs = runs(5);
    let peak = vla_benches::peak::measure();
    println!(
        "threads {} · f32 kernel {:?} · FMA peak {:.1} GFLOP/s measured, {:.1} at 2 FMA ports",
        vla_kernels::dispatch::threads(),
        Backend::detect_f32(),
        peak.fma_gflops,
        peak.theoretical_gflops()
    );
    for (label, m, n, k) in shapes {
        let (x, w, wb) = gemm_operands(m, n, k);
        let mut y = vec![0.0f32; m * n];
        let (x, w, wb) = (&x[..], &w[..], &wb[..]);
        let mut cases: Vec<Case> = vec![
            (
                "gemm crate f32",
                Box::new(|y| matmul::f32_gemm_crate_into(x, w, None, Output::from(y), m, n, k)),
            ),
            (
                "gemm crate bf16 (widened blocks)",
                Box::new(|y| {
                    let block = matmul::packed::WIDENED_BLOCK;
                    matmul::packed::bf16_packed_in_blocks(
                        x,
                        wb,
                        None,
                        Output::from(y),
                        m,
                        n,
                        k,
                        block,
                    )
                }),
            ),
        ];
        cases.push(("faer f32", Box::new(|y| faer_into(x, w, y, m, n, k))));
        #[cfg(target_arch = "x86_64")]
        if Backend::available_f32().contains(&Backend::Avx2) {
            use matmul::packed_avx2::{gemm_into, Weights};
            cases.push((
                "ours f32",
                Box::new(|y| gemm_into(x, Weights::F32(w), None, Output::from(y), m, n, k)),
            ));
            cases.push((
                "ours bf16",
                Box::new(|y| gemm_into(x, Weights::Bf16(wb), None, Output::from(y), m, n, k)),
            ));
        }
        if m < 64 {
            // the action expert's rows: the dot-product tiles the linear layers run there
            let f32_tiles = Backend::detect_f32();
            let bf16_tiles = Backend::for_bf16_rows(m);
            cases.push((
                "dot tiles f32",
                Box::new(move |y| matmul::matmul_f32_with(f32_tiles, x, w, None, y, m, n, k)),
            ));
            cases.push((
                "dot tiles bf16",
                Box::new(move |y| matmul::matmul_bf16_with(bf16_tiles, x, wb, None, y, m, n, k)),
            ));
        }
        // Every case must compute the same product before its time means anything.
        let mut first = vec![0.0f32; m * n];
        cases[0].1(&mut first);
        let scale = try_max_abs(&first).unwrap_or_else(|e| panic!("{}: {e}", cases[0].0));
        for (name, f) in cases.iter_mut().skip(1) {
            // NaN-filled, so an element a case never writes fails the comparison.
            y.fill(f32::NAN);
            f(&mut y);
            assert_close(
                &format!("{name} against the gemm crate"),
                &y,
                &first,
                1e-2 * scale,
            );
        }
        let mut ms = vec![Vec::new(); cases.len()];
        for run in 0..=n_runs {
            for (c, (_, f)) in cases.iter_mut().enumerate() {
                let t = std::time::Instant::now();
                f(&mut y);
                if run > 0 {
                    ms[c].push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        let gflop = 2.0 * (m * n * k) as f64 / 1e9;
        let base = median(&ms[0]);
        println!("{label} (m {m}, n {n}, k {k})");
        for ((name, _), s) in cases.iter().zip(&ms) {
            let t = median(s);
            println!(
                "    {name:<34} {t:>9.2} ms  {:>6.1} GFLOP/s ({:>3.0} % of measured peak)  ×{:.3} of gemm crate f32",
                gflop / (t / 1e3),
                100.0 * gflop / (t / 1e3) / peak.fma_gflops,
                t / base
            );
        }
    }
}

/// `y = x · wᵀ` on faer's matmul, on as many threads as our kernels use.
fn faer_into(x: &[f32], w: &[f32], y: &mut [f32], m: usize, n: usize, k: usize) {
    use faer::{linalg::matmul::matmul, Accum, MatMut, MatRef, Par};
    let x = MatRef::from_row_major_slice(x, m, k);
    let wt = MatRef::from_row_major_slice(w, n, k).transpose();
    let y = MatMut::from_row_major_slice_mut(y, m, n);
    let threads = std::num::NonZero::new(vla_kernels::dispatch::threads())
        .unwrap_or(std::num::NonZero::<usize>::MIN);
    matmul(y, Accum::Replace, x, wt, 1.0f32, Par::Rayon(threads));
}
