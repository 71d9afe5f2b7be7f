//! Hand-written CPU GEMM for the linear layers: `y[m, n] = Σ_k x[m, k] · w[n, k] (+ bias[n])`,
//! with `w` in the checkpoint's own layout (out × in, row-major), so no weight is repacked or
//! copied to multiply.
//!
//! Two element types share one blocking scheme ([`tiling`]):
//! * f32 weights (the parity mode): AVX-512F FMAs, 16 products per instruction (AVX2 + FMA:
//!   8, `avx2.rs`; aarch64 NEON: 4, `neon.rs`);
//! * bf16 weights: activations rounded to bf16 once per call, then AVX512-BF16 `vdpbf16ps`
//!   (32 bf16 products summed pairwise into 16 f32 lanes per instruction), f32 accumulation;
//!   without AVX512-BF16, the f32 kernel's FMAs on bf16 values widened in registers.
//!
//! Both are dot-product kernels over a 6 × 4 tile of (activation row, weight row) pairs:
//! 10 loads feed 24 multiply-adds per K-step (24 accumulators, 4 weight registers and one
//! activation register of the 32), the accumulators are reduced horizontally once at the end
//! of K. Work is split over blocks of weight rows with rayon (the same global pool candle's
//! own GEMM uses, so the two never oversubscribe the cores); a block is sized to stay in L2
//! while every activation tile streams past it.
//!
//! Where the CPU has AMX, bf16 calls of at least [`AMX_MIN_ROWS`] rows run on its tiles
//! instead (`crate::amx`): same bf16 products, f32 sums, a different summation order. Many
//! f32 rows go through the `gemm` crate's packed kernels ([`packed`]).
//!
//! Without any of these vector units at run time (or below a `VLA_CPU` cap), a portable
//! scalar kernel computes the same sums; [`Backend::detect_f32`] / [`Backend::detect_bf16`] say which one runs.
//!
//! [`AMX_MIN_ROWS`]: crate::dispatch::AMX_MIN_ROWS

use half::bf16;

use crate::bf16::to_bf16;
use crate::cpu;
use crate::dispatch::Backend;
use crate::output::Output;
use contract::{add_bias, check};
use tiling::for_each_column_block;

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod contract;
#[cfg(target_arch = "aarch64")]
mod neon;
pub mod packed;
#[cfg(target_arch = "x86_64")]
pub mod packed_avx2;
mod scalar;
#[cfg(test)]
mod tests;
mod tiling;

pub use packed::{
    bf16_packed_into, f32_gemm_crate_into, f32_packed_into, gemm_strided, many_rows_kernel_name,
    matmul_f32_packed, Strided,
};

/// `y (m × n) = x (m × k) · wᵀ`, `w` is (n × k) f32, all row-major; `bias` (n) is added; on
/// `backend`'s tiles, or the best the machine has below it ([`Backend::usable`]).
#[allow(clippy::too_many_arguments)]
pub fn matmul_f32_with(
    backend: Backend,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    y: &mut [f32],
    m: usize,
    n: usize,
    k: usize,
) {
    f32_into(backend, x, w, bias, Output::from(y), m, n, k)
}

/// [`matmul_f32_with`] into an output that may start uninitialised.
#[allow(clippy::too_many_arguments)]
pub fn f32_into(
    backend: Backend,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    mut y: Output,
    m: usize,
    n: usize,
    k: usize,
) {
    check(x.len(), w.len(), bias.map(<[f32]>::len), y.len, m, n, k);
    let backend = backend.usable();
    if k == 0 {
        y.zero();
    } else {
        for_each_column_block(y.ptr, n, k, 4, |out, n0, n1| {
            // SAFETY: `out` is y, and this block writes only its own columns n0..n1.
            unsafe {
                match backend {
                    #[cfg(target_arch = "x86_64")]
                    Backend::Avx512 => avx512::block_f32(x, w, out, m, n, k, n0, n1),
                    #[cfg(target_arch = "x86_64")]
                    Backend::Avx2 => avx2::block_f32(x, w, out, m, n, k, n0, n1),
                    #[cfg(target_arch = "aarch64")]
                    Backend::Neon => neon::block_f32(x, w, out, m, n, k, n0, n1),
                    _ => scalar::block(x, w, out, m, n, k, n0, n1, |v: &f32| *v),
                }
            }
        });
    }
    // SAFETY: the first K-slice of every tile stores (not adds) its sums, so with k > 0 every
    // element was written; with k = 0 all were zeroed.
    add_bias(unsafe { y.written() }, bias, n);
}

/// `y (m × n) = x (m × k) · wᵀ` with `w` (n × k) bf16: `x` is rounded to bf16 (nearest even),
/// products are summed in f32. `bias` (n, f32) is added in f32.
pub fn matmul_bf16(
    x: &[f32],
    w: &[bf16],
    bias: Option<&[f32]>,
    y: &mut [f32],
    m: usize,
    n: usize,
    k: usize,
) {
    bf16_into(
        Backend::for_bf16_rows(m),
        x,
        w,
        None,
        bias,
        Output::from(y),
        m,
        n,
        k,
    )
}

#[allow(clippy::too_many_arguments)]
pub fn matmul_bf16_with(
    backend: Backend,
    x: &[f32],
    w: &[bf16],
    bias: Option<&[f32]>,
    y: &mut [f32],
    m: usize,
    n: usize,
    k: usize,
) {
    bf16_into(backend, x, w, None, bias, Output::from(y), m, n, k)
}

/// [`matmul_bf16_with`] into an output that may start uninitialised; `prepacked` (the same
/// weights in tile order) is used where the call runs on AMX.
#[allow(clippy::too_many_arguments)]
pub fn bf16_into(
    backend: Backend,
    x: &[f32],
    w: &[bf16],
    prepacked: Option<&AmxWeights>,
    bias: Option<&[f32]>,
    mut y: Output,
    m: usize,
    n: usize,
    k: usize,
) {
    check(x.len(), w.len(), bias.map(<[f32]>::len), y.len, m, n, k);
    // Asked for a kernel the machine does not have: the next one down computes the same sums.
    let backend = backend.usable();
    // Only AMX reads the repacked weights.
    #[cfg(not(target_arch = "x86_64"))]
    let _ = prepacked;
    if m == 0 || n == 0 || k == 0 {
        y.zero();
    } else {
        #[cfg(target_arch = "x86_64")]
        if backend == Backend::Amx {
            let prepacked = prepacked.map(|p| &p.packed);
            amx_with_leftover_columns(x, w, prepacked, &mut y, m, n, k);
            // SAFETY: the tiles store every row of the first n/16·16 columns on their first
            // K-chunk, and the leftover columns are copied in.
            add_bias(unsafe { y.written() }, bias, n);
            return;
        }
        let xb = to_bf16(x);
        for_each_column_block(y.ptr, n, k, 2, |out, n0, n1| {
            // SAFETY: `out` is y, and this block writes only its own columns n0..n1.
            unsafe {
                match backend {
                    #[cfg(target_arch = "x86_64")]
                    Backend::Avx512Bf16 => avx512::block_bf16(&xb, w, out, m, n, k, n0, n1),
                    #[cfg(target_arch = "x86_64")]
                    Backend::Avx512 => avx512::block_bf16_widened(&xb, w, out, m, n, k, n0, n1),
                    #[cfg(target_arch = "x86_64")]
                    Backend::Avx2 => avx2::block_bf16_widened(&xb, w, out, m, n, k, n0, n1),
                    #[cfg(target_arch = "aarch64")]
                    Backend::Neon => neon::block_bf16_widened(&xb, w, out, m, n, k, n0, n1),
                    _ => scalar::block(&xb, w, out, m, n, k, n0, n1, |v: &bf16| v.to_f32()),
                }
            }
        });
    }
    // SAFETY: as in `f32_into`, the first K-slice of every tile stores its sums.
    add_bias(unsafe { y.written() }, bias, n);
}

/// bf16 weights repacked once into AMX tile order, for a layer that runs many times with few
/// rows (the action expert): [`matmul_bf16_prepacked`] then skips the per-call repacking.
pub struct AmxWeights {
    #[cfg(target_arch = "x86_64")]
    packed: crate::amx::PackedWeights,
}

impl std::fmt::Debug for AmxWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("AmxWeights")
    }
}

impl AmxWeights {
    /// `w` (n × k) repacked, or `None` where the machine has no AMX (nothing to gain).
    pub fn new(w: &[bf16], n: usize, k: usize) -> Option<Self> {
        if !cpu::amx() {
            return None;
        }
        #[cfg(target_arch = "x86_64")]
        return Some(Self {
            packed: crate::amx::PackedWeights::new(w, n, k),
        });
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (w, n, k);
            None
        }
    }
}

/// [`matmul_bf16`] with `w` also given repacked: the same sums (bit for bit), without the
/// per-call repacking when the call runs on AMX tiles.
#[allow(clippy::too_many_arguments)]
pub fn matmul_bf16_prepacked(
    x: &[f32],
    w: &[bf16],
    packed: &AmxWeights,
    bias: Option<&[f32]>,
    y: &mut [f32],
    m: usize,
    n: usize,
    k: usize,
) {
    bf16_into(
        Backend::for_bf16_rows(m),
        x,
        w,
        Some(packed),
        bias,
        Output::from(y),
        m,
        n,
        k,
    )
}

/// AMX computes whole 16-column tiles; the last n % 16 columns (weight rows, contiguous at the
/// end of w) go through the vector kernel and are copied into place.
#[cfg(target_arch = "x86_64")]
fn amx_with_leftover_columns(
    x: &[f32],
    w: &[bf16],
    prepacked: Option<&crate::amx::PackedWeights>,
    y: &mut Output,
    m: usize,
    n: usize,
    k: usize,
) {
    // SAFETY: y.ptr is valid for the m × n writes (checked by the caller) and ours alone.
    unsafe { crate::amx::matmul_bf16(x, w, prepacked, y.ptr, m, n, k) };
    let covered = n / 16 * 16;
    if covered < n {
        let rest = n - covered;
        let mut y_rest = vec![0.0f32; m * rest];
        matmul_bf16_with(
            Backend::detect_bf16_vector(),
            x,
            &w[covered * k..],
            None,
            &mut y_rest,
            m,
            rest,
            k,
        );
        for (i, part) in y_rest.chunks_exact(rest).enumerate() {
            // SAFETY: row i's columns covered..n lie inside y (m × n), apart from y_rest.
            unsafe {
                std::ptr::copy_nonoverlapping(part.as_ptr(), y.ptr.add(i * n + covered), rest)
            };
        }
    }
}
