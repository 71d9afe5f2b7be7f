//! The AVX-512 dot-product tiles: an R × C tile (R ≤ MR activation rows, C ≤ NR weight
//! rows) of full-K dot products, f32 FMAs or AVX512-BF16 `vdpbf16ps`, reduced horizontally
//! once at the end of K.
//!
//! The loops index the register arrays by tile row and column on purpose: their bounds are
//! the const tile sizes, so each tile shape unrolls into straight-line code.
#![allow(clippy::needless_range_loop)]

use std::arch::x86_64::*;

use half::bf16;

use super::tiling::{column_block, MR, NR};

/// Sums each of four vectors' 16 lanes: `[Σa, Σb, Σc, Σd]`.
#[inline]
#[target_feature(enable = "avx512f,avx512dq")]
unsafe fn reduce4(a: __m512, b: __m512, c: __m512, d: __m512) -> __m128 {
    let ab = _mm512_add_ps(_mm512_unpacklo_ps(a, b), _mm512_unpackhi_ps(a, b));
    let cd = _mm512_add_ps(_mm512_unpacklo_ps(c, d), _mm512_unpackhi_ps(c, d));
    let abcd = _mm512_add_ps(
        _mm512_castpd_ps(_mm512_unpacklo_pd(
            _mm512_castps_pd(ab),
            _mm512_castps_pd(cd),
        )),
        _mm512_castpd_ps(_mm512_unpackhi_pd(
            _mm512_castps_pd(ab),
            _mm512_castps_pd(cd),
        )),
    );
    let half = _mm256_add_ps(
        _mm512_castps512_ps256(abcd),
        _mm512_extractf32x8_ps::<1>(abcd),
    );
    _mm_add_ps(
        _mm256_castps256_ps128(half),
        _mm256_extractf128_ps::<1>(half),
    )
}

/// Writes the `rows × cols` corner of a tile's sums (`acc[r][c]`) to y.
#[inline]
#[target_feature(enable = "avx512f,avx512dq")]
unsafe fn store_tile<const R: usize, const C: usize>(
    acc: &[[__m512; NR]; MR],
    y: *mut f32,
    ldy: usize,
    add: bool,
) {
    let zero = _mm512_setzero_ps();
    for r in 0..R {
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

/// One R × C tile of f32 dot products over the full K.
#[inline]
#[target_feature(enable = "avx512f,avx512dq")]
unsafe fn tile_f32<const R: usize, const C: usize>(
    x: *const f32,
    w: *const f32,
    y: *mut f32,
    k: usize,
    ld: usize,
    ldy: usize,
    add: bool,
) {
    let mut acc = [[_mm512_setzero_ps(); NR]; MR];
    let full = k / 16 * 16;
    let mut p = 0;
    while p < full {
        let mut wv = [_mm512_setzero_ps(); NR];
        for c in 0..C {
            wv[c] = _mm512_loadu_ps(w.add(c * ld + p));
        }
        for r in 0..R {
            let xv = _mm512_loadu_ps(x.add(r * ld + p));
            for c in 0..C {
                acc[r][c] = _mm512_fmadd_ps(xv, wv[c], acc[r][c]);
            }
        }
        p += 16;
    }
    if p < k {
        let mask: __mmask16 = (1u32 << (k - p)) as u16 - 1;
        let mut wv = [_mm512_setzero_ps(); NR];
        for c in 0..C {
            wv[c] = _mm512_maskz_loadu_ps(mask, w.add(c * ld + p));
        }
        for r in 0..R {
            let xv = _mm512_maskz_loadu_ps(mask, x.add(r * ld + p));
            for c in 0..C {
                acc[r][c] = _mm512_fmadd_ps(xv, wv[c], acc[r][c]);
            }
        }
    }
    store_tile::<R, C>(&acc, y, ldy, add);
}

/// One R × C tile of bf16 dot products (`vdpbf16ps`) over the full K, f32 sums.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512bf16")]
unsafe fn tile_bf16<const R: usize, const C: usize>(
    x: *const u16,
    w: *const u16,
    y: *mut f32,
    k: usize,
    ld: usize,
    ldy: usize,
    add: bool,
) {
    let mut acc = [[_mm512_setzero_ps(); NR]; MR];
    let full = k / 32 * 32;
    let mut p = 0;
    let zero = _mm512_setzero_si512();
    while p < full {
        let mut wv = [zero; NR];
        for c in 0..C {
            wv[c] = _mm512_loadu_si512(w.add(c * ld + p) as *const _);
        }
        for r in 0..R {
            let xv: __m512bh =
                std::mem::transmute(_mm512_loadu_si512(x.add(r * ld + p) as *const _));
            for c in 0..C {
                acc[r][c] = _mm512_dpbf16_ps(
                    acc[r][c],
                    xv,
                    std::mem::transmute::<__m512i, __m512bh>(wv[c]),
                );
            }
        }
        p += 32;
    }
    if p < k {
        let mask: __mmask32 = ((1u64 << (k - p)) - 1) as u32;
        let mut wv = [zero; NR];
        for c in 0..C {
            wv[c] = _mm512_maskz_loadu_epi16(mask, w.add(c * ld + p) as *const i16);
        }
        for r in 0..R {
            let xv: __m512bh = std::mem::transmute(_mm512_maskz_loadu_epi16(
                mask,
                x.add(r * ld + p) as *const i16,
            ));
            for c in 0..C {
                acc[r][c] = _mm512_dpbf16_ps(
                    acc[r][c],
                    xv,
                    std::mem::transmute::<__m512i, __m512bh>(wv[c]),
                );
            }
        }
    }
    store_tile::<R, C>(&acc, y, ldy, add);
}

/// One R × C tile of bf16 dot products over the full K on plain AVX-512F: both operands'
/// bf16 values widened to f32 in registers (a bf16 is the upper half of an f32), f32 FMAs.
/// For CPUs without AVX512-BF16: f32's arithmetic, half its memory traffic.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
unsafe fn tile_bf16_widened<const R: usize, const C: usize>(
    x: *const u16,
    w: *const u16,
    y: *mut f32,
    k: usize,
    ld: usize,
    ldy: usize,
    add: bool,
) {
    #[inline(always)]
    unsafe fn widen(half: __m256i) -> __m512 {
        _mm512_castsi512_ps(_mm512_slli_epi32::<16>(_mm512_cvtepu16_epi32(half)))
    }
    let mut acc = [[_mm512_setzero_ps(); NR]; MR];
    let full = k / 16 * 16;
    let mut p = 0;
    while p < full {
        let mut wv = [_mm512_setzero_ps(); NR];
        for c in 0..C {
            wv[c] = widen(_mm256_loadu_si256(w.add(c * ld + p) as *const __m256i));
        }
        for r in 0..R {
            let xv = widen(_mm256_loadu_si256(x.add(r * ld + p) as *const __m256i));
            for c in 0..C {
                acc[r][c] = _mm512_fmadd_ps(xv, wv[c], acc[r][c]);
            }
        }
        p += 16;
    }
    if p < k {
        let mask: __mmask16 = (1u32 << (k - p)) as u16 - 1;
        let mut wv = [_mm512_setzero_ps(); NR];
        for c in 0..C {
            wv[c] = widen(_mm256_maskz_loadu_epi16(
                mask,
                w.add(c * ld + p) as *const i16,
            ));
        }
        for r in 0..R {
            let xv = widen(_mm256_maskz_loadu_epi16(
                mask,
                x.add(r * ld + p) as *const i16,
            ));
            for c in 0..C {
                acc[r][c] = _mm512_fmadd_ps(xv, wv[c], acc[r][c]);
            }
        }
    }
    store_tile::<R, C>(&acc, y, ldy, add);
}

column_block!(
    /// Output columns n0..n1 of every activation row, f32 weights.
    block_f32, f32, f32, tile_f32
);
column_block!(
    /// The same for bf16 weights with AVX512-BF16 (activations already rounded to bf16).
    block_bf16, bf16, u16, tile_bf16
);
column_block!(
    /// The same for bf16 weights on plain AVX-512F (activations already rounded to bf16).
    block_bf16_widened, bf16, u16, tile_bf16_widened
);
