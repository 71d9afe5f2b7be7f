//! The AVX2 + FMA dot-product tiles, for x86-64 CPUs without AVX-512 (most laptops, NUCs,
//! AMD Zen 2/3): the blocking and the R × C tiles (R ≤ MR activation rows, C ≤ NR weight
//! rows) of the AVX-512 kernels, on 8-lane f32 FMAs.
//!
//! Sixteen registers cannot hold a 6 × 4 tile's 24 accumulators, so a tile's rows run in
//! groups ([`GROUP`] rows for f32, [`BF16_GROUP`] for bf16), each weight vector loaded once
//! per group and K-step. bf16 values are widened in registers: a bf16 is the upper half of
//! an f32, so of 16 bf16 loaded as eight 32-bit lanes, a shift left by 16 gives the
//! even-indexed ones as f32 and masking the low half the odd-indexed ones. Activations and
//! weights are split the same way, so each half is an ordinary dot product and their sum is
//! the whole one. (Measured at the action expert's 50 rows, these tiles run bf16 as fast as
//! f32; widening the activations once per call instead would save a third of the widening
//! work, untried.)
//!
//! The loops index the register arrays by row and column on purpose: their bounds are const
//! tile sizes, so each shape unrolls into straight-line code.
#![allow(clippy::needless_range_loop)]

use std::arch::x86_64::*;

use half::bf16;

use super::tiling::{column_block, full_k_kernel, pad_tail, tile_in_row_groups, NR};

/// Activation rows per register group, f32: 12 accumulators, 3 activation vectors, 1 weight.
const GROUP: usize = 3;
/// The same for bf16: 8 accumulators, each row's and weight's two widened halves, the mask.
const BF16_GROUP: usize = 2;

type Acc = [[__m256; NR]; GROUP];

#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn zero() -> Acc {
    [[_mm256_setzero_ps(); NR]; GROUP]
}

/// Sums each of four vectors' 8 lanes: `[Σa, Σb, Σc, Σd]`.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn reduce4(a: __m256, b: __m256, c: __m256, d: __m256) -> __m128 {
    // [a01 a23 b01 b23 | a45 a67 b45 b67], then [a0123 b0123 c0123 d0123 | a4567 … d4567].
    let abcd = _mm256_hadd_ps(_mm256_hadd_ps(a, b), _mm256_hadd_ps(c, d));
    _mm_add_ps(
        _mm256_castps256_ps128(abcd),
        _mm256_extractf128_ps::<1>(abcd),
    )
}

/// Writes the `G × C` corner of a group's sums (`acc[r][c]`) to y.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn store_group<const G: usize, const C: usize>(
    acc: &Acc,
    y: *mut f32,
    ldy: usize,
    add: bool,
) {
    let zero = _mm256_setzero_ps();
    for r in 0..G {
        let pick = |c: usize| if c < C { acc[r][c] } else { zero };
        let sums = reduce4(pick(0), pick(1), pick(2), pick(3));
        let mut lanes = [0.0f32; 4];
        _mm_storeu_ps(lanes.as_mut_ptr(), sums);
        for (c, &v) in lanes.iter().enumerate().take(C) {
            let out = y.add(r * ldy + c);
            *out = if add { *out + v } else { v };
        }
    }
}

/// One K-step of 8 f32: `acc[r][c] += x[r] · w[c]` lane-wise, rows `ldx` and `ldw` apart.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn step_f32<const G: usize, const C: usize>(
    acc: &mut Acc,
    x: *const f32,
    w: *const f32,
    ldx: usize,
    ldw: usize,
) {
    let mut xv = [_mm256_setzero_ps(); GROUP];
    for r in 0..G {
        xv[r] = _mm256_loadu_ps(x.add(r * ldx));
    }
    for c in 0..C {
        let wv = _mm256_loadu_ps(w.add(c * ldw));
        for r in 0..G {
            acc[r][c] = _mm256_fmadd_ps(xv[r], wv, acc[r][c]);
        }
    }
}

/// The even-indexed bf16 of eight 32-bit lanes, as f32.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn widen_even(v: __m256i) -> __m256 {
    _mm256_castsi256_ps(_mm256_slli_epi32::<16>(v))
}

/// The odd-indexed bf16 of eight 32-bit lanes, as f32.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn widen_odd(v: __m256i) -> __m256 {
    _mm256_castsi256_ps(_mm256_and_si256(
        v,
        _mm256_set1_epi32(0xffff_0000u32 as i32),
    ))
}

/// One K-step of 16 bf16 for at most [`BF16_GROUP`] rows: each 32-bit lane widened into its
/// even- and odd-indexed value at once, so no loaded vector is needed again later (loading it
/// twice, the compiler would keep it in a register and spill accumulators).
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn step_bf16<const G: usize, const C: usize>(
    acc: &mut Acc,
    x: *const u16,
    w: *const u16,
    ldx: usize,
    ldw: usize,
) {
    let load = |p: *const u16| _mm256_loadu_si256(p as *const __m256i);
    let mut xe = [_mm256_setzero_ps(); GROUP];
    let mut xo = [_mm256_setzero_ps(); GROUP];
    for r in 0..G {
        let v = load(x.add(r * ldx));
        (xe[r], xo[r]) = (widen_even(v), widen_odd(v));
    }
    for c in 0..C {
        let v = load(w.add(c * ldw));
        let (we, wo) = (widen_even(v), widen_odd(v));
        for r in 0..G {
            acc[r][c] = _mm256_fmadd_ps(xe[r], we, acc[r][c]);
            acc[r][c] = _mm256_fmadd_ps(xo[r], wo, acc[r][c]);
        }
    }
}

full_k_kernel!("avx2,fma", group_f32, f32, 8, zero(), step_f32, store_group);
full_k_kernel!(
    "avx2,fma",
    group_bf16,
    u16,
    16,
    zero(),
    step_bf16,
    store_group
);
tile_in_row_groups!("avx2,fma", tile_f32, f32, group_f32, GROUP);
tile_in_row_groups!("avx2,fma", tile_bf16_widened, u16, group_bf16, BF16_GROUP);

column_block!(
    /// Output columns n0..n1 of every activation row, f32 weights.
    block_f32, f32, f32, tile_f32
);
column_block!(
    /// The same for bf16 weights (activations already rounded to bf16), widened to f32.
    block_bf16_widened, bf16, u16, tile_bf16_widened
);
