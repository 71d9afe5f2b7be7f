//! Our packed GEMM for AVX2 + FMA, for many rows of f32 weights (the prefix, the vision tower)
//! and bf16 weights from a few dozen rows (those and the action expert's 50) on x86-64 CPUs
//! without AVX-512: BLIS's loop nest around a 6 × 16 register tile,
//! `y (m × n) = x (m × k) · wᵀ` with `w` (n × k, the checkpoint's layout) f32 or bf16.
//!
//! Why not the `gemm` crate ([`super::packed`]) there: a packed GEMM copies every weight panel
//! into its own layout before multiplying, and here that copy widens bf16 weights to f32 on
//! the way. So bf16 runs f32's micro-kernel with half the weight reads and no separate
//! widening pass, where the `gemm` crate needs the weights widened into a buffer first and
//! then packs that buffer again.
//!
//! Loop nest (BLIS): the weight rows are split over the threads; per thread, panels of
//! [`NC`] weight rows × [`KC`] of K are packed into 16-row slivers (k-major, so each K-step
//! of a sliver is two vectors), activation blocks of [`MC`] rows × [`KC`] into 6-row slivers
//! (each K-step six scalars to broadcast), and each 6 × 16 tile of y accumulates its 12
//! vector sums over the block's K in registers. The first K-panel stores into y, the others
//! add, so y need not start initialised.
#![allow(clippy::needless_range_loop)]

use std::arch::x86_64::*;
use std::cell::RefCell;

use half::bf16;

use crate::dispatch::threads;
use crate::output::{Output, SendPtr};

use super::contract::{add_bias, check};

/// Activation rows of a register tile.
const MR: usize = 6;
/// Weight rows (output columns) of a register tile: two 8-lane vectors.
const NR: usize = 16;
/// K of one packed panel.
pub(super) const KC: usize = 512;
/// Activation rows of a packed block (144 KiB at [`KC`]), which stays in L2.
pub(super) const MC: usize = 72;
/// Weight rows of a packed panel (2 MiB at [`KC`]). [`KC`], [`MC`] and this were chosen by a
/// sweep on a Zen 2 (`prefix_gemm` bench, docs/speed.md): against BLIS's Zen blocking
/// (256, 144, 4080) a longer K and smaller blocks were faster at the model's shapes, by about
/// as much as the machine's noise on the smaller ones.
pub(super) const NC: usize = 1024;

/// The weights of [`gemm_into`]: n × k, row-major.
#[derive(Clone, Copy)]
pub enum Weights<'a> {
    /// The many-row f32 products on AVX2 CPUs ([`super::packed::rows_on_our_avx2`]).
    F32(&'a [f32]),
    /// Widened to f32 exactly (a bf16 is an f32's upper half) as the panels are packed.
    Bf16(&'a [bf16]),
}

impl Weights<'_> {
    fn len(&self) -> usize {
        match self {
            Weights::F32(w) => w.len(),
            Weights::Bf16(w) => w.len(),
        }
    }
}

thread_local! {
    /// Each thread's packing buffers (activation block, weight panel), kept between calls.
    static PACKS: RefCell<(Vec<f32>, Vec<f32>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// `y (m × n) = x (m × k) · wᵀ (+ bias)` on this module's kernel. The CPU must have AVX2 and
/// FMA (the caller checks: `Backend::Avx2` or above).
///
/// For bf16 weights, `x` is used as given: the caller rounds it to bf16 first where the bf16
/// contract asks for it ([`super::bf16_packed_into`] does).
pub fn gemm_into(
    x: &[f32],
    w: Weights,
    bias: Option<&[f32]>,
    mut y: Output,
    m: usize,
    n: usize,
    k: usize,
) {
    check(x.len(), w.len(), bias.map(<[f32]>::len), y.len, m, n, k);
    assert!(
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
        "packed_avx2::gemm_into needs AVX2 and FMA"
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        y.zero();
    } else {
        let slivers = n.div_ceil(NR);
        let per_thread = slivers.div_ceil(threads().max(1)) * NR;
        let out = SendPtr(y.ptr);
        rayon::scope(|s| {
            for c0 in (0..n).step_by(per_thread) {
                let c1 = (c0 + per_thread).min(n);
                s.spawn(move |_| {
                    PACKS.with(|packs| {
                        let (a_pack, b_pack) = &mut *packs.borrow_mut();
                        // SAFETY: AVX2 + FMA checked above; this task writes only y's
                        // columns c0..c1, which no other task touches.
                        unsafe { columns(x, w, out.get(), (m, n, k), (c0, c1), a_pack, b_pack) }
                    })
                });
            }
        });
    }
    // SAFETY: every column range of y was written (or it was zeroed).
    add_bias(unsafe { y.written() }, bias, n);
}

/// y's columns `c0..c1`, all rows: the BLIS loops over panels, blocks and tiles.
#[target_feature(enable = "avx2,fma")]
unsafe fn columns(
    x: &[f32],
    w: Weights,
    y: *mut f32,
    (m, n, k): (usize, usize, usize),
    (c0, c1): (usize, usize),
    a_pack: &mut Vec<f32>,
    b_pack: &mut Vec<f32>,
) {
    a_pack.resize(MC.div_ceil(MR) * MR * KC, 0.0);
    b_pack.resize(NC.div_ceil(NR) * NR * KC, 0.0);
    for jc in (c0..c1).step_by(NC) {
        let nc = NC.min(c1 - jc);
        for pc in (0..k).step_by(KC) {
            let kc = KC.min(k - pc);
            match w {
                Weights::F32(w) => pack_weights(b_pack, &(w, k), (jc, nc), (pc, kc)),
                Weights::Bf16(w) => pack_weights(b_pack, &(w, k), (jc, nc), (pc, kc)),
            }
            for ic in (0..m).step_by(MC) {
                let mc = MC.min(m - ic);
                pack_activations(a_pack, x, (ic, mc), (pc, kc), k);
                for jr in 0..nc.div_ceil(NR) {
                    let cols = NR.min(nc - jr * NR);
                    let b = b_pack.as_ptr().add(jr * NR * kc);
                    for ir in 0..mc.div_ceil(MR) {
                        let rows = MR.min(mc - ir * MR);
                        let a = a_pack.as_ptr().add(ir * MR * kc);
                        let c = y.add((ic + ir * MR) * n + jc + jr * NR);
                        tile(kc, a, b, c, n, pc > 0, rows, cols);
                    }
                }
            }
        }
    }
}

/// Weight rows as the packing reads them: 8 consecutive values of K as one f32 vector, or one.
trait Rows {
    /// # Safety
    /// `p + 8 ≤ k`, and the CPU has AVX2.
    unsafe fn load8(&self, r: usize, p: usize) -> __m256;
    fn get(&self, r: usize, p: usize) -> f32;
}

impl Rows for (&[f32], usize) {
    #[inline(always)]
    unsafe fn load8(&self, r: usize, p: usize) -> __m256 {
        _mm256_loadu_ps(self.0.as_ptr().add(r * self.1 + p))
    }
    #[inline(always)]
    fn get(&self, r: usize, p: usize) -> f32 {
        self.0[r * self.1 + p]
    }
}

impl Rows for (&[bf16], usize) {
    /// Widened: each 16 bits become an f32's upper half (exact).
    #[inline(always)]
    unsafe fn load8(&self, r: usize, p: usize) -> __m256 {
        let halves = _mm_loadu_si128(self.0.as_ptr().add(r * self.1 + p) as *const __m128i);
        _mm256_castsi256_ps(_mm256_slli_epi32::<16>(_mm256_cvtepu16_epi32(halves)))
    }
    #[inline(always)]
    fn get(&self, r: usize, p: usize) -> f32 {
        f32::from_bits((self.0[r * self.1 + p].to_bits() as u32) << 16)
    }
}

/// Weight rows `jc..jc+nc`, K `pc..pc+kc` into 16-row slivers, each k-major (`[p][16]`):
/// 8 × 8 blocks are loaded by row and transposed in registers; a partial group of 8 rows and
/// the K left over past a multiple of 8 are copied one value at a time, zeros past the panel.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn pack_weights(
    pack: &mut [f32],
    w: &impl Rows,
    (jc, nc): (usize, usize),
    (pc, kc): (usize, usize),
) {
    let k8 = kc / 8 * 8;
    for s in 0..nc.div_ceil(NR) {
        let sliver = pack.as_mut_ptr().add(s * NR * kc);
        for half in 0..2 {
            let r0 = s * NR + half * 8;
            let full = r0 + 8 <= nc;
            if full {
                for p in (0..k8).step_by(8) {
                    let rows: [__m256; 8] = std::array::from_fn(|i| w.load8(jc + r0 + i, pc + p));
                    let cols = transpose8(rows);
                    for q in 0..8 {
                        _mm256_storeu_ps(sliver.add((p + q) * NR + half * 8), cols[q]);
                    }
                }
            }
            for p in if full { k8 } else { 0 }..kc {
                for i in 0..8 {
                    let r = r0 + i;
                    let v = if r < nc { w.get(jc + r, pc + p) } else { 0.0 };
                    *sliver.add(p * NR + half * 8 + i) = v;
                }
            }
        }
    }
}

/// The 8 × 8 transpose: `out[q]` holds element q of each of `rows`.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
    let t0 = _mm256_unpacklo_ps(r[0], r[1]);
    let t1 = _mm256_unpackhi_ps(r[0], r[1]);
    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
    [
        _mm256_permute2f128_ps::<0x20>(u0, u4),
        _mm256_permute2f128_ps::<0x20>(u1, u5),
        _mm256_permute2f128_ps::<0x20>(u2, u6),
        _mm256_permute2f128_ps::<0x20>(u3, u7),
        _mm256_permute2f128_ps::<0x31>(u0, u4),
        _mm256_permute2f128_ps::<0x31>(u1, u5),
        _mm256_permute2f128_ps::<0x31>(u2, u6),
        _mm256_permute2f128_ps::<0x31>(u3, u7),
    ]
}

/// Activation rows `ic..ic+mc`, K `pc..pc+kc` into 6-row slivers, each k-major (`[p][6]`),
/// zeros past the block's last row.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn pack_activations(
    pack: &mut [f32],
    x: &[f32],
    (ic, mc): (usize, usize),
    (pc, kc): (usize, usize),
    k: usize,
) {
    for s in 0..mc.div_ceil(MR) {
        let sliver = &mut pack[s * MR * kc..(s + 1) * MR * kc];
        for i in 0..MR {
            let r = s * MR + i;
            if r < mc {
                let row = &x[(ic + r) * k + pc..(ic + r) * k + pc + kc];
                for (p, &v) in row.iter().enumerate() {
                    sliver[p * MR + i] = v;
                }
            } else {
                for p in 0..kc {
                    sliver[p * MR + i] = 0.0;
                }
            }
        }
    }
}

/// One 6 × 16 tile of y (`rows` × `cols` of it inside y): the K-panel's products summed in
/// 12 registers, then stored (`add`: added to y's values).
#[inline]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile(
    kc: usize,
    a: *const f32,
    b: *const f32,
    c: *mut f32,
    ldc: usize,
    add: bool,
    rows: usize,
    cols: usize,
) {
    // y's tile is read (or written) only after the K loop: fetch its lines now, so that they
    // arrive while the loop runs rather than stall the stores (y rarely fits in cache).
    for i in 0..rows {
        let out = c.add(i * ldc) as *const i8;
        _mm_prefetch::<_MM_HINT_T0>(out);
        _mm_prefetch::<_MM_HINT_T0>(out.add(60));
    }
    let mut acc = [[_mm256_setzero_ps(); 2]; MR];
    for p in 0..kc {
        let b0 = _mm256_loadu_ps(b.add(p * NR));
        let b1 = _mm256_loadu_ps(b.add(p * NR + 8));
        for i in 0..MR {
            let ai = _mm256_broadcast_ss(&*a.add(p * MR + i));
            acc[i][0] = _mm256_fmadd_ps(ai, b0, acc[i][0]);
            acc[i][1] = _mm256_fmadd_ps(ai, b1, acc[i][1]);
        }
    }
    if rows == MR && cols == NR {
        for i in 0..MR {
            let out = c.add(i * ldc);
            for h in 0..2 {
                let v = if add {
                    _mm256_add_ps(_mm256_loadu_ps(out.add(h * 8)), acc[i][h])
                } else {
                    acc[i][h]
                };
                _mm256_storeu_ps(out.add(h * 8), v);
            }
        }
    } else {
        let mut lanes = [0.0f32; MR * NR];
        for i in 0..MR {
            _mm256_storeu_ps(lanes.as_mut_ptr().add(i * NR), acc[i][0]);
            _mm256_storeu_ps(lanes.as_mut_ptr().add(i * NR + 8), acc[i][1]);
        }
        for i in 0..rows {
            for j in 0..cols {
                let out = c.add(i * ldc + j);
                let v = lanes[i * NR + j];
                *out = if add { *out + v } else { v };
            }
        }
    }
}
