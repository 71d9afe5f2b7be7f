//! The `gemm` crate's packed f32 kernels (the ones candle's matmul uses), called directly:
//! for many rows they beat the dot-product tiles (`cargo bench -p vla-benches --bench matmul`
//! compares the two and candle's matmul in one run), and the CPU attention runs its strided
//! products on them.

use crate::dispatch::threads;
use crate::output::Output;

use super::contract::{add_bias, check};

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

/// [`matmul_f32_packed`] into an output that may start uninitialised.
pub fn f32_packed_into(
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
