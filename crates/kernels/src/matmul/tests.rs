//! The kernels against a triple loop in f64, and the paths against each other.

use super::*;
use crate::cpu::CpuLevel;
use crate::test_support::{levels_of_this_arch, max_abs_diff, not_run, why_not_here};

/// Deterministic values in [-1, 1).
fn values(len: usize, seed: u64) -> Vec<f32> {
    crate::test_values::values(len, seed, 1.0)
}

/// Straightforward triple loop in f64.
fn reference(x: &[f64], w: &[f64], bias: Option<&[f32]>, m: usize, n: usize, k: usize) -> Vec<f64> {
    let mut y = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut acc = bias.map_or(0.0, |b| b[j] as f64);
            for p in 0..k {
                acc += x[i * k + p] * w[j * k + p];
            }
            y[i * n + j] = acc;
        }
    }
    y
}

const SHAPES: &[(usize, usize, usize)] = &[
    (1, 1, 1),
    (1, 7, 3),
    (3, 5, 17),
    (4, 4, 16),
    (4, 4, 32),
    (5, 9, 31),
    (7, 13, 33),
    (13, 37, 65),
    (50, 33, 100),
    (9, 130, 588),
    (17, 64, 1031),
    (2, 300, 4304),
    // AMX: pairs of 16-row tiles, a single tile, a row tail; 32-column panels, a lone
    // 16-column tile, leftover columns; several K-chunks with a partial last step.
    (70, 80, 1100),
    (33, 48, 513),
    (64, 1, 32),
];

/// max |got − want| / k, failing on a NaN or an infinity (the outputs start NaN, so an element
/// a kernel never writes fails here) and on a length mismatch.
#[track_caller]
fn max_err(what: &str, got: &[f32], want: &[f64], k: usize) -> f64 {
    // f32 summation of k products of magnitude ≤ 1 errs by at most ~k·ε·Σ|terms|: scale
    // the tolerance with k. A wrong index or a missed tail errs by O(1).
    max_abs_diff(what, got, want) / k.max(1) as f64
}

/// The kernel of each level (`None`: the level has none of its own for these weights).
fn backend_of(level: CpuLevel, bf16_weights: bool) -> Option<Backend> {
    Some(match level {
        CpuLevel::Scalar => Backend::Scalar,
        CpuLevel::Neon => Backend::Neon,
        CpuLevel::Avx2 => Backend::Avx2,
        CpuLevel::Avx512 => Backend::Avx512,
        CpuLevel::Avx512Bf16 if bf16_weights => Backend::Avx512Bf16,
        CpuLevel::Amx if bf16_weights => Backend::Amx,
        _ => return None,
    })
}

/// After a test ran `ran` (the kernels that computed, as `usable` resolved them): every level
/// this CPU has within the `VLA_CPU` cap ran its own kernel, and each one it lacks printed
/// `NOT RUN` (and is not counted).
fn every_level_ran(test: &str, ran: &[Backend], bf16_weights: bool) {
    for level in levels_of_this_arch() {
        let Some(backend) = backend_of(level, bf16_weights) else {
            continue;
        };
        match why_not_here(level) {
            Some(why) => {
                not_run(level, &why, test);
                assert!(!ran.contains(&backend), "{test}: {backend:?} ran: {why}?");
            }
            None => assert!(ran.contains(&backend), "{test}: {backend:?} never ran"),
        }
    }
}

/// The kernel tests below run every kernel in `available_*`: those lists must hold every
/// kernel this CPU has within the `VLA_CPU` cap (each resolving to itself, not to another), or
/// a kernel would go untested; and none it lacks.
#[test]
fn the_tests_cover_every_kernel_this_cpu_has() {
    let (f32s, bf16s) = (Backend::available_f32(), Backend::available_bf16());
    for level in levels_of_this_arch() {
        let here = why_not_here(level);
        for (bf16_weights, list) in [(false, &f32s), (true, &bf16s)] {
            let Some(backend) = backend_of(level, bf16_weights) else {
                continue;
            };
            assert_eq!(
                list.contains(&backend),
                here.is_none(),
                "{backend:?} (bf16 weights: {bf16_weights}): {here:?}"
            );
            if here.is_none() {
                assert_eq!(backend.usable(), backend);
            }
        }
        if let Some(why) = here {
            not_run(level, &why, "kernel lists");
        }
    }
    assert!(f32s.contains(&Backend::Scalar) && bf16s.contains(&Backend::Scalar));
}

#[test]
fn f32_kernels_match_the_triple_loop() {
    let mut ran = Vec::new();
    for &(m, n, k) in SHAPES {
        let x = values(m * k, 1 + m as u64);
        let w = values(n * k, 2 + n as u64);
        let bias = values(n, 3);
        let want = reference(
            &x.iter().map(|&v| v as f64).collect::<Vec<_>>(),
            &w.iter().map(|&v| v as f64).collect::<Vec<_>>(),
            Some(&bias),
            m,
            n,
            k,
        );
        for backend in Backend::available_f32() {
            // The kernel that runs is the one asked for, not a lower one in its place.
            assert_eq!(backend.usable(), backend);
            ran.push(backend);
            let mut y = vec![f32::NAN; m * n];
            matmul_f32_with(backend, &x, &w, Some(&bias), &mut y, m, n, k);
            let err = max_err(&format!("{backend:?} f32 ({m}, {n}, {k})"), &y, &want, k);
            assert!(
                err < 1e-6,
                "{backend:?} f32 ({m}, {n}, {k}): scaled error {err}"
            );
        }
        let mut y = vec![f32::NAN; m * n];
        matmul_f32_packed(&x, &w, Some(&bias), &mut y, m, n, k);
        let err = max_err(&format!("packed f32 ({m}, {n}, {k})"), &y, &want, k);
        assert!(err < 1e-6, "packed f32 ({m}, {n}, {k}): scaled error {err}");
        let mut y = vec![f32::NAN; m * n];
        f32_gemm_crate_into(&x, &w, Some(&bias), Output::from(&mut y[..]), m, n, k);
        let err = max_err(&format!("gemm crate f32 ({m}, {n}, {k})"), &y, &want, k);
        assert!(
            err < 1e-6,
            "gemm crate f32 ({m}, {n}, {k}): scaled error {err}"
        );
    }
    every_level_ran("f32 kernels", &ran, false);
}

/// Shapes that cross every block edge of our AVX2 packed GEMM (its activation blocks, K panels
/// and weight panels, the latter per thread on two threads, and the 6 × 16 tiles) with ragged
/// ends, besides [`SHAPES`].
#[cfg(target_arch = "x86_64")]
const PACKED_AVX2_SHAPES: &[(usize, usize, usize)] = {
    use packed_avx2::{KC, MC, NC};
    &[
        (MC + 9, 2 * NC + 40, KC + 77),
        (97, 17, KC + 1),
        (6, 16, 8),
        (2 * MC + 2, 40, 7),
    ]
};

#[cfg(target_arch = "x86_64")]
#[test]
fn our_avx2_packed_gemm_matches_the_triple_loop() {
    use packed_avx2::{gemm_into, Weights};
    if let Some(why) = why_not_here(CpuLevel::Avx2) {
        not_run(CpuLevel::Avx2, &why, "our packed AVX2 GEMM");
        return;
    }
    for &(m, n, k) in SHAPES.iter().chain(PACKED_AVX2_SHAPES) {
        let x = values(m * k, 21 + m as u64);
        let w = values(n * k, 22 + n as u64);
        let bias = values(n, 23);
        let as_f64 = |v: &[f32]| v.iter().map(|&v| v as f64).collect::<Vec<_>>();
        let want = reference(&as_f64(&x), &as_f64(&w), Some(&bias), m, n, k);
        let mut y = vec![f32::NAN; m * n];
        gemm_into(
            &x,
            Weights::F32(&w),
            Some(&bias),
            Output::from(&mut y[..]),
            m,
            n,
            k,
        );
        let err = max_err(
            &format!("our packed AVX2 f32 ({m}, {n}, {k})"),
            &y,
            &want,
            k,
        );
        assert!(
            err < 1e-6,
            "our packed AVX2 f32 ({m}, {n}, {k}): scaled error {err}"
        );

        // bf16 weights, widened while packed, on activations already rounded to bf16: the
        // products are exact, so only the summation differs from the reference.
        let wb: Vec<bf16> = w.iter().map(|&v| bf16::from_f32(v)).collect();
        let xr: Vec<f32> = x.iter().map(|&v| bf16::from_f32(v).to_f32()).collect();
        let wr: Vec<f64> = wb.iter().map(|v| v.to_f64()).collect();
        let want = reference(&as_f64(&xr), &wr, None, m, n, k);
        let mut y = vec![f32::NAN; m * n];
        gemm_into(
            &xr,
            Weights::Bf16(&wb),
            None,
            Output::from(&mut y[..]),
            m,
            n,
            k,
        );
        let err = max_err(
            &format!("our packed AVX2 bf16 ({m}, {n}, {k})"),
            &y,
            &want,
            k,
        );
        assert!(
            err < 1e-6,
            "our packed AVX2 bf16 ({m}, {n}, {k}): scaled error {err}"
        );
    }
}

#[test]
fn bf16_kernels_match_the_triple_loop_on_rounded_inputs() {
    let mut ran = Vec::new();
    for &(m, n, k) in SHAPES {
        let x = values(m * k, 11 + k as u64);
        let w: Vec<bf16> = values(n * k, 12 + m as u64)
            .into_iter()
            .map(bf16::from_f32)
            .collect();
        // The kernel rounds x to bf16; products of two bf16 are exact in f32, so only the
        // f32 summation differs from the f64 reference.
        let xr: Vec<f64> = x.iter().map(|&v| bf16::from_f32(v).to_f64()).collect();
        let wr: Vec<f64> = w.iter().map(|v| v.to_f64()).collect();
        let want = reference(&xr, &wr, None, m, n, k);
        for backend in Backend::available_bf16() {
            assert_eq!(backend.usable(), backend);
            ran.push(backend);
            let mut y = vec![f32::NAN; m * n];
            matmul_bf16_with(backend, &x, &w, None, &mut y, m, n, k);
            let err = max_err(&format!("{backend:?} bf16 ({m}, {n}, {k})"), &y, &want, k);
            assert!(
                err < 1e-6,
                "{backend:?} bf16 ({m}, {n}, {k}): scaled error {err}"
            );
        }
        // The linear layers' many-row entry point (on AVX2 our packed GEMM, which rounds x).
        let mut y = vec![f32::NAN; m * n];
        bf16_packed_into(&x, &w, None, Output::from(&mut y[..]), m, n, k);
        let err = max_err(&format!("bf16_packed_into ({m}, {n}, {k})"), &y, &want, k);
        assert!(
            err < 1e-6,
            "bf16_packed_into ({m}, {n}, {k}): scaled error {err}"
        );
        // Widened onto the packed kernels: in one block, and in blocks of weight rows × K
        // that leave ragged ends.
        for block in [(n, k), (1, k), (7, 5), (3, 64)] {
            let mut y = vec![f32::NAN; m * n];
            let out = Output::from(&mut y[..]);
            packed::bf16_packed_in_blocks(&x, &w, None, out, m, n, k, block);
            let err = max_err(
                &format!("packed bf16 in blocks of {block:?} ({m}, {n}, {k})"),
                &y,
                &want,
                k,
            );
            assert!(
                err < 1e-6,
                "packed bf16 in blocks of {block:?} ({m}, {n}, {k}): scaled error {err}"
            );
        }
    }
    every_level_ran("bf16 kernels", &ran, true);
}

/// Weights repacked once give the very sums of the per-call repacking — on AMX tiles where
/// the CPU has them (over several K-chunks, ragged K, one-tile last panels and leftover
/// columns), and through the ordinary kernels where it has not or the rows are too few.
#[test]
fn prepacked_bf16_weights_give_the_same_sums() {
    let amx = AmxWeights::new(&[bf16::ZERO; 16], 1, 16).is_some();
    assert_eq!(amx, Backend::detect_bf16() == Backend::Amx);
    assert_eq!(amx, why_not_here(CpuLevel::Amx).is_none());
    if let Some(why) = why_not_here(CpuLevel::Amx) {
        // Without AMX nothing is repacked: there is no second path to compare.
        not_run(CpuLevel::Amx, &why, "prepacked AMX weights");
        return;
    }
    for &(m, n, k) in SHAPES
        .iter()
        .chain(&[(50, 48, 4100), (17, 80, 2048), (33, 100, 70)])
    {
        let x = values(m * k, 21 + k as u64);
        let w: Vec<bf16> = values(n * k, 22 + m as u64)
            .into_iter()
            .map(bf16::from_f32)
            .collect();
        let bias = values(n, 23);
        let mut want = vec![f32::NAN; m * n];
        matmul_bf16(&x, &w, Some(&bias), &mut want, m, n, k);
        let packed = AmxWeights::new(&w, n, k).expect("AMX repacks");
        let mut got = vec![f32::NAN; m * n];
        matmul_bf16_prepacked(&x, &w, &packed, Some(&bias), &mut got, m, n, k);
        // Every element written (finite: the buffers start NaN), and bit for bit the same.
        let what = format!("prepacked ({m}, {n}, {k})");
        assert_eq!(max_abs_diff(&what, &got, &want), 0.0, "{what}");
        let same = got
            .iter()
            .zip(&want)
            .all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(same, "{what} differs");
    }
}

/// The vector rounding equals `half`'s scalar one on every kind of value: ties both
/// ways, sticky bits, the largest finite values (rounding up to ∞), ∞, NaNs with payloads,
/// denormals, zeros — and on a sweep of ordinary bit patterns, with a ragged tail.
#[test]
fn vector_bf16_rounding_equals_the_scalar_one() {
    let mut bits: Vec<u32> = vec![
        0x3f80_8000,
        0x3f81_8000,
        0x3f80_8001,
        0x3f80_7fff,
        0x7f7f_ffff,
        0x7f7f_7fff,
        0xff7f_ffff,
        0x7f80_0000,
        0xff80_0000,
        0x7f80_0001,
        0x7fc0_0000,
        0xffff_ffff,
        0x7fa0_1234,
        0x0000_0001,
        0x0000_8000,
        0x0001_8000,
        0x807f_ffff,
        0x0000_0000,
        0x8000_0000,
    ];
    bits.extend((0..100_003u32).map(|i| i.wrapping_mul(2_654_435_761)));
    let src: Vec<f32> = bits.iter().map(|&b| f32::from_bits(b)).collect();
    for level in [CpuLevel::Scalar, CpuLevel::Avx2, CpuLevel::Avx512] {
        // `round_into_bf16_at` falls back to a lower level the CPU has: that would test the
        // lower one twice and claim this one.
        if let Some(why) = why_not_here(level) {
            not_run(level, &why, "vector bf16 rounding");
            continue;
        }
        for len in [0, 1, 7, 8, 9, 15, 16, 17, src.len()] {
            let mut got = vec![bf16::ZERO; len];
            crate::bf16::round_into_bf16_at(level, &src[..len], &mut got);
            for (g, &v) in got.iter().zip(&src) {
                let want = bf16::from_f32(v);
                assert_eq!(
                    g.to_bits(),
                    want.to_bits(),
                    "{level:?}: {:#010x}",
                    v.to_bits()
                );
            }
        }
    }
}

/// An empty K gives zeros (plus the bias) from every entry point: the kernels' K loops
/// write nothing then, so the output (NaN here, uninitialised in the linear layers) must
/// be zeroed explicitly.
#[test]
fn an_empty_k_gives_the_bias() {
    let (m, n) = (20, 37);
    let bias = values(n, 3);
    let want: Vec<f32> = (0..m * n).map(|i| bias[i % n]).collect();
    let w: Vec<bf16> = Vec::new();
    let mut runs: Vec<(&str, Vec<f32>)> = Vec::new();
    for backend in Backend::available_f32() {
        let mut y = vec![f32::NAN; m * n];
        matmul_f32_with(backend, &[], &[], Some(&bias), &mut y, m, n, 0);
        runs.push(("f32", y));
    }
    let mut y = vec![f32::NAN; m * n];
    matmul_f32_packed(&[], &[], Some(&bias), &mut y, m, n, 0);
    runs.push(("f32 packed", y));
    let mut y = vec![f32::NAN; m * n];
    bf16_packed_into(&[], &w, Some(&bias), Output::from(&mut y[..]), m, n, 0);
    runs.push(("bf16 packed", y));
    for backend in Backend::available_bf16() {
        let mut y = vec![f32::NAN; m * n];
        matmul_bf16_with(backend, &[], &w, Some(&bias), &mut y, m, n, 0);
        runs.push(("bf16", y));
    }
    for (name, y) in runs {
        assert_eq!(y, want, "{name}");
    }
}

#[test]
fn bf16_rounding_is_nearest_even() {
    // 1 + 2^-8 lies halfway between two bf16 values: ties go to the even mantissa (1.0).
    let x = [1.0 + 1.0 / 256.0, 1.0 + 3.0 / 256.0, -2.5];
    let b = to_bf16(&x);
    assert_eq!(b[0].to_f32(), 1.0);
    assert_eq!(b[1].to_f32(), 1.0 + 4.0 / 256.0);
    assert_eq!(b[2].to_f32(), -2.5);
}
