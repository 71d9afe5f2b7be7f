//! The aarch64 NEON dot-product tiles (Jetson Orin's Cortex-A78AE, Raspberry Pi 5's A76,
//! Graviton, Apple silicon): the blocking and the R × C tiles (R ≤ MR activation rows, C ≤ NR
//! weight rows) of the x86 kernels, on 4-lane f32 FMAs (`fmla`).
//!
//! Thirty-two registers hold a whole 6 × 4 tile for f32: 24 accumulators, 4 weight vectors
//! and one activation vector. bf16 values are widened in registers — a bf16 is the upper half
//! of an f32, and `shll`/`shll2` shift eight of them into the upper halves of two f32 vectors
//! — so each loaded vector takes two registers, and the bf16 tiles run their rows in groups
//! of [`BF16_GROUP`]: 12 accumulators, 8 widened weight vectors, 2 widened activations.
//! ARMv8.6's BFDOT/BFMMLA would beat the widening where a CPU has them; Rust's intrinsics
//! for them are not stable yet.
//!
//! The loops index the register arrays by row and column on purpose: their bounds are const
//! tile sizes, so each shape unrolls into straight-line code.
#![allow(clippy::needless_range_loop)]

use std::arch::aarch64::*;

use half::bf16;

use super::tiling::{column_block, full_k_kernel, pad_tail, tile_in_row_groups, MR, NR};

/// Activation rows per register group of the bf16 tiles.
const BF16_GROUP: usize = 3;

type Acc = [[float32x4_t; NR]; MR];

#[inline]
#[target_feature(enable = "neon")]
unsafe fn zero() -> Acc {
    [[vdupq_n_f32(0.0); NR]; MR]
}

/// Writes the `R × C` corner of the sums (`acc[r][c]`, each reduced across its lanes) to y.
#[inline]
#[target_feature(enable = "neon")]
unsafe fn store<const R: usize, const C: usize>(acc: &Acc, y: *mut f32, ldy: usize, add: bool) {
    for r in 0..R {
        for c in 0..C {
            let v = vaddvq_f32(acc[r][c]);
            let out = y.add(r * ldy + c);
            *out = if add { *out + v } else { v };
        }
    }
}

/// One K-step of 4 f32: `acc[r][c] += x[r] · w[c]` lane-wise, rows `ldx` and `ldw` apart.
#[inline]
#[target_feature(enable = "neon")]
unsafe fn step_f32<const R: usize, const C: usize>(
    acc: &mut Acc,
    x: *const f32,
    w: *const f32,
    ldx: usize,
    ldw: usize,
) {
    let mut wv = [vdupq_n_f32(0.0); NR];
    for c in 0..C {
        wv[c] = vld1q_f32(w.add(c * ldw));
    }
    for r in 0..R {
        let xv = vld1q_f32(x.add(r * ldx));
        for c in 0..C {
            acc[r][c] = vfmaq_f32(acc[r][c], xv, wv[c]);
        }
    }
}

/// Eight bf16 at `p` as two f32 vectors: the first four and the last four.
#[inline]
#[target_feature(enable = "neon")]
unsafe fn widen(p: *const u16) -> (float32x4_t, float32x4_t) {
    let v = vld1q_u16(p);
    (
        vreinterpretq_f32_u32(vshll_n_u16::<16>(vget_low_u16(v))),
        vreinterpretq_f32_u32(vshll_high_n_u16::<16>(v)),
    )
}

/// One K-step of 8 bf16 for at most [`BF16_GROUP`] rows, widened.
#[inline]
#[target_feature(enable = "neon")]
unsafe fn step_bf16<const G: usize, const C: usize>(
    acc: &mut Acc,
    x: *const u16,
    w: *const u16,
    ldx: usize,
    ldw: usize,
) {
    let zero = vdupq_n_f32(0.0);
    let mut wv = [(zero, zero); NR];
    for c in 0..C {
        wv[c] = widen(w.add(c * ldw));
    }
    for r in 0..G {
        let (lo, hi) = widen(x.add(r * ldx));
        for c in 0..C {
            acc[r][c] = vfmaq_f32(acc[r][c], lo, wv[c].0);
            acc[r][c] = vfmaq_f32(acc[r][c], hi, wv[c].1);
        }
    }
}

// f32: the whole tile at once; bf16: rows in groups.
full_k_kernel!("neon", tile_f32, f32, 4, zero(), step_f32, store);
full_k_kernel!("neon", group_bf16, u16, 8, zero(), step_bf16, store);
tile_in_row_groups!("neon", tile_bf16_widened, u16, group_bf16, BF16_GROUP);

column_block!(
    /// Output columns n0..n1 of every activation row, f32 weights.
    block_f32, f32, f32, tile_f32
);
column_block!(
    /// The same for bf16 weights (activations already rounded to bf16), widened to f32.
    block_bf16_widened, bf16, u16, tile_bf16_widened
);
