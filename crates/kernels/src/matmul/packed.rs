//! The many-row products: the `gemm` crate's packed f32 kernels (the ones candle's matmul
//! uses), called directly, and on CPUs whose top level is AVX2 our packed GEMM
//! ([`super::packed_avx2`]):
//! for many rows they beat the dot-product tiles (`cargo bench -p vla-benches --bench matmul`
//! compares the two and candle's matmul in one run), and the CPU attention runs its strided
//! products on them. bf16 weights on CPUs without AMX reach the crate's kernels widened, block
//! by block ([`bf16_packed_in_blocks`]), which beats every bf16 dot-product tile at hundreds
//! of rows, `vdpbf16ps` included; our AVX2 GEMM instead widens them while packing, with no
//! separate pass (on a Zen 3 that pass made bf16 slower than f32).

use std::mem::MaybeUninit;

use half::bf16;
use rayon::prelude::*;

use crate::bf16::to_bf16;
use crate::dispatch::{threads, Backend};
use crate::output::Output;

use super::contract::{add_bias, check};
#[cfg(target_arch = "x86_64")]
use super::packed_avx2::Weights;

/// Weight rows × K of one block [`bf16_packed_into`] widens: 2 MiB of f32, which stays in L2
/// for the packed kernel to read, with rows enough that its per-call packing of the
/// activations is a small part of the products.
pub const WIDENED_BLOCK: (usize, usize) = (512, 1024);

/// Whether many-row products run on our AVX2 packed GEMM ([`super::packed_avx2`]) rather than
/// the `gemm` crate: where AVX2 + FMA is this CPU's top f32 level (or `VLA_CPU` caps it
/// there). On a Zen 2 ours was faster than the crate in f32 over a whole chunk and on most
/// of the model's shapes in the kernel bench once its blocking was tuned, and it keeps bf16
/// no slower than f32, where widening into the crate had made bf16 slower (docs/speed.md).
/// Which row counts count as many is the linear layer's choice (`vla_backbone::linear`).
pub fn rows_on_our_avx2() -> bool {
    cfg!(target_arch = "x86_64") && Backend::detect_f32() == Backend::Avx2
}

/// The kernel the linear layers run for many rows (the prefix, the vision tower) on this CPU,
/// for reports: AMX tiles for bf16 where the CPU has them, else [`f32_packed_into`]'s /
/// [`bf16_packed_into`]'s.
pub fn many_rows_kernel_name(bf16_weights: bool) -> &'static str {
    match (bf16_weights, Backend::detect_bf16(), rows_on_our_avx2()) {
        (false, _, true) => "packed-avx2-fma",
        (false, _, false) => "gemm-crate-packed-f32",
        (true, Backend::Amx, _) => "amx-bf16-tdpbf16ps",
        (true, _, true) => "packed-avx2-fma-bf16-widened-in-packing",
        (true, _, false) => "gemm-crate-packed-f32-bf16-widened-blocks",
    }
}

/// `y (m × n) = x (m × k) · wᵀ (+ bias)` on the packed kernels.
pub fn matmul_f32_packed(
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    y: &mut [f32],
    m: usize,
    n: usize,
    k: usize,
) {
    f32_packed_into(x, w, bias, Output::from(y), m, n, k)
}

/// [`matmul_f32_packed`] into an output that may start uninitialised: our AVX2 GEMM where
/// [`rows_on_our_avx2`], else the `gemm` crate.
pub fn f32_packed_into(
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    y: Output,
    m: usize,
    n: usize,
    k: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if rows_on_our_avx2() {
        return super::packed_avx2::gemm_into(x, Weights::F32(w), bias, y, m, n, k);
    }
    f32_gemm_crate_into(x, w, bias, y, m, n, k)
}

/// [`f32_packed_into`] on the `gemm` crate whatever the CPU (tests and benches compare).
pub fn f32_gemm_crate_into(
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    mut y: Output,
    m: usize,
    n: usize,
    k: usize,
) {
    check(x.len(), w.len(), bias.map(<[f32]>::len), y.len, m, n, k);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        y.zero();
    } else {
        // y is m × n row-major, x is m × k row-major, and wᵀ is k × n with element (p, j) at
        // w[j·k + p] (row stride 1, column stride k). Not accumulating, gemm never reads y.
        // SAFETY: the strides describe exactly the buffers whose lengths `check` verified.
        unsafe {
            gemm_strided(
                (m, n, k),
                Strided::row_major(y.ptr, n),
                Strided::row_major(x.as_ptr(), k),
                Strided::column_major(w.as_ptr(), k),
                false,
                true,
            );
        }
    }
    // SAFETY: gemm wrote all of y (or it was zeroed).
    add_bias(unsafe { y.written() }, bias, n);
}

/// `y (m × n) = x (m × k) · wᵀ (+ bias)` with `w` (n × k) bf16, as [`super::matmul_bf16`]
/// computes it — `x` rounded to bf16, products summed in f32 — on the packed f32 kernels:
/// blocks of weight rows are widened to f32 (exactly) and multiplied in turn, and the rounded
/// activations are held as f32. Products of two bf16 are exact in f32, so only the summation
/// order differs from the dot-product kernels.
pub fn bf16_packed_into(
    x: &[f32],
    w: &[bf16],
    bias: Option<&[f32]>,
    y: Output,
    m: usize,
    n: usize,
    k: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if rows_on_our_avx2() {
        return super::packed_avx2::gemm_into(&rounded(x), Weights::Bf16(w), bias, y, m, n, k);
    }
    let (rows, depth) = WIDENED_BLOCK;
    bf16_packed_in_blocks(x, w, bias, y, m, n, k, (rows, depth))
}

/// [`bf16_packed_into`] with blocks of `rows` weight rows × `depth` of K (tests use small
/// ones).
#[allow(clippy::too_many_arguments)]
pub fn bf16_packed_in_blocks(
    x: &[f32],
    w: &[bf16],
    bias: Option<&[f32]>,
    mut y: Output,
    m: usize,
    n: usize,
    k: usize,
    (rows, depth): (usize, usize),
) {
    check(x.len(), w.len(), bias.map(<[f32]>::len), y.len, m, n, k);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        y.zero();
    } else {
        let xr = rounded(x);
        let (rows, depth) = (rows.clamp(1, n), depth.clamp(1, k));
        // Every block is written before it is read: no zero-filling.
        let mut widened: Vec<f32> = Vec::with_capacity(rows * depth);
        for n0 in (0..n).step_by(rows) {
            let n1 = (n0 + rows).min(n);
            for k0 in (0..k).step_by(depth) {
                let kl = depth.min(k - k0);
                let block = &mut widened.spare_capacity_mut()[..(n1 - n0) * kl];
                block
                    .par_chunks_mut(kl)
                    .zip(w[n0 * k..n1 * k].par_chunks(k))
                    .for_each(|(o, row)| {
                        for (o, &v) in o.iter_mut().zip(&row[k0..k0 + kl]) {
                            o.write(widen(v));
                        }
                    });
                // SAFETY: the loop above wrote every element of the block.
                let block = unsafe { &*(block as *const [MaybeUninit<f32>] as *const [f32]) };
                // y's columns n0..n1 (row stride n) get x's columns k0..k0+kl times the block
                // (k-major, so column-major as wᵀ); the first K-block stores, the others add.
                // SAFETY: the strides address only y's columns n0..n1 (m × n, checked), x's
                // m × k values and the block's (n1 − n0) × kl.
                unsafe {
                    gemm_strided(
                        (m, n1 - n0, kl),
                        Strided::row_major(y.ptr.add(n0), n),
                        Strided::row_major(xr.as_ptr().add(k0), k),
                        Strided::column_major(block.as_ptr(), kl),
                        k0 > 0,
                        true,
                    );
                }
            }
        }
    }
    // SAFETY: gemm wrote every column block of y (or it was zeroed).
    add_bias(unsafe { y.written() }, bias, n);
}

/// The activations rounded to bf16 (the bf16 contract) and held as f32 for the f32 kernels.
fn rounded(x: &[f32]) -> Vec<f32> {
    to_bf16(x).into_iter().map(widen).collect()
}

/// A bf16 value as f32: its 16 bits are the f32's upper half (exact; NaNs stay NaNs). The
/// shift compiles to vector code, which `bf16::to_f32`'s NaN branch keeps from happening.
#[inline]
fn widen(v: bf16) -> f32 {
    f32::from_bits((v.to_bits() as u32) << 16)
}

/// A matrix operand given by its first element and its row and column strides (elements).
#[derive(Clone, Copy)]
pub struct Strided<P> {
    pub ptr: P,
    pub row_stride: isize,
    pub col_stride: isize,
}

impl<P> Strided<P> {
    pub fn row_major(ptr: P, row_len: usize) -> Self {
        Self {
            ptr,
            row_stride: row_len as isize,
            col_stride: 1,
        }
    }

    pub fn column_major(ptr: P, column_len: usize) -> Self {
        Self {
            ptr,
            row_stride: 1,
            col_stride: column_len as isize,
        }
    }
}

/// `dst (m × n) = lhs (m × k) · rhs (k × n)`, or `dst += …` with `accumulate`, on the `gemm`
/// crate's packed kernels, any strides; `parallel` splits the call over rayon's pool (leave it
/// off when the caller already runs one call per thread).
///
/// # Safety
/// Every element the shapes and strides address must lie inside its buffer, and `dst` must
/// not overlap the operands or be written by anyone else during the call.
pub unsafe fn gemm_strided(
    (m, n, k): (usize, usize, usize),
    dst: Strided<*mut f32>,
    lhs: Strided<*const f32>,
    rhs: Strided<*const f32>,
    accumulate: bool,
    parallel: bool,
) {
    let parallelism = if parallel {
        gemm::Parallelism::Rayon(threads())
    } else {
        gemm::Parallelism::None
    };
    // gemm computes dst = α·dst + β·lhs·rhs, reading dst only when asked to.
    gemm::gemm(
        m,
        n,
        k,
        dst.ptr,
        dst.col_stride,
        dst.row_stride,
        accumulate,
        lhs.ptr,
        lhs.col_stride,
        lhs.row_stride,
        rhs.ptr,
        rhs.col_stride,
        rhs.row_stride,
        if accumulate { 1.0 } else { 0.0 },
        1.0,
        false,
        false,
        false,
        parallelism,
    );
}
