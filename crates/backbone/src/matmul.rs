//! Hand-written CPU GEMM for the linear layers: `y[m, n] = Σ_k x[m, k] · w[n, k] (+ bias[n])`,
//! with `w` in the checkpoint's own layout (out × in, row-major), so no weight is repacked or
//! copied to multiply.
//!
//! Two element types share one blocking scheme:
//! * f32 weights (the parity mode): AVX-512F FMAs, 16 products per instruction;
//! * bf16 weights: activations rounded to bf16 once per call, then AVX512-BF16 `vdpbf16ps`
//!   (32 bf16 products summed pairwise into 16 f32 lanes per instruction), f32 accumulation.
//!
//! Both are dot-product kernels over a 6 × 4 tile of (activation row, weight row) pairs:
//! 10 loads feed 24 multiply-adds per K-step (24 accumulators, 4 weight registers and one
//! activation register of the 32), the accumulators are reduced horizontally
//! once at the end of K. Work is split over blocks of weight rows with rayon (the same global
//! pool candle's own GEMM uses, so the two never oversubscribe the cores); a block is sized
//! to stay in L2 while every activation tile streams past it.
//!
//! Where the CPU has AMX, bf16 calls of at least [`AMX_MIN_ROWS`] rows run on its tiles
//! instead (`crate::amx`): same bf16 products, f32 sums, a different summation order.
//!
//! Without AVX-512 (or AVX512-BF16) at run time, a portable scalar kernel computes the same
//! sums; [`Backend::detect_f32`] / [`Backend::detect_bf16`] say which one runs.

use half::bf16;
use rayon::prelude::*;

/// Which kernel a matmul call runs on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// AMX tiles (`tdpbf16ps`), bf16 only.
    Amx,
    Avx512,
    Scalar,
}

impl Backend {
    /// The f32 kernel: AVX-512F when the CPU has it.
    pub fn detect_f32() -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Backend::Avx512;
        }
        Backend::Scalar
    }

    /// The bf16 kernel: AMX tiles when the CPU and OS allow them, else AVX-512F +
    /// AVX512-BF16 (`vdpbf16ps`) when the CPU has both.
    pub fn detect_bf16() -> Self {
        if amx_available() {
            return Backend::Amx;
        }
        Self::detect_bf16_vector()
    }

    /// The bf16 vector kernel, leaving AMX aside: for calls with too few rows for tiles.
    pub fn detect_bf16_vector() -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512bf16")
        {
            return Backend::Avx512;
        }
        Backend::Scalar
    }
}

/// Threads the kernels (and candle's own GEMM) split work over: rayon's global pool.
pub fn threads() -> usize {
    rayon::current_num_threads()
}

/// The kernel the linear layers run for f32 or bf16 weights on this CPU, for reports.
pub fn kernel_name(bf16_weights: bool) -> &'static str {
    match (
        bf16_weights,
        bf16_weights
            .then(Backend::detect_bf16)
            .unwrap_or_else(Backend::detect_f32),
    ) {
        (_, Backend::Amx) => "amx-bf16-tdpbf16ps",
        (false, Backend::Avx512) => "avx512f-fma",
        (false, Backend::Scalar) => "scalar-f32",
        (true, Backend::Avx512) => "avx512bf16-vdpbf16ps",
        (true, Backend::Scalar) => "scalar-bf16",
    }
}

const MR: usize = 6;
const NR: usize = 4;
/// Bytes of weight rows one task keeps hot in L2 while the activation tiles stream past.
const BLOCK_BYTES: usize = 512 * 1024;
/// Bytes of one row's K-slice: an MR-row activation tile of 6 × 4 KiB stays in L1.
const KC_BYTES: usize = 4096;

/// The output pointer handed to parallel tasks that each write disjoint columns.
#[derive(Clone, Copy)]
pub(crate) struct SendPtr(pub(crate) *mut f32);
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

/// Splits N into blocks of weight rows, a multiple of NR, small enough for L2 and numerous
/// enough to keep every thread busy.
fn block_rows(n: usize, k: usize, elem_bytes: usize) -> usize {
    let threads = rayon::current_num_threads().max(1);
    let by_cache = (BLOCK_BYTES / (k * elem_bytes).clamp(1, KC_BYTES)).max(NR);
    let by_threads = n.div_ceil(4 * threads).max(NR);
    let rows = by_cache.min(by_threads);
    rows.div_ceil(NR) * NR
}

/// `y (m × n) = x (m × k) · wᵀ`, `w` is (n × k) f32, all row-major; `bias` (n) is added.
pub fn matmul_f32(
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    y: &mut [f32],
    m: usize,
    n: usize,
    k: usize,
) {
    matmul_f32_with(Backend::detect_f32(), x, w, bias, y, m, n, k)
}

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
pub(crate) fn f32_into(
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
    if k == 0 {
        y.zero();
    } else {
        for_each_column_block(y.ptr, n, k, 4, |out, n0, n1| {
            // SAFETY: `out` is y, and this block writes only its own columns n0..n1.
            unsafe {
                match backend {
                    #[cfg(target_arch = "x86_64")]
                    Backend::Avx512 => avx512::block_f32(x, w, out, m, n, k, n0, n1),
                    _ => scalar_block(x, w, out, m, n, k, n0, n1, |v: &f32| *v),
                }
            }
        });
    }
    // SAFETY: the first K-slice of every tile stores (not adds) its sums, so with k > 0 every
    // element was written; with k = 0 all were zeroed.
    add_bias(unsafe { y.written() }, bias, n);
}

/// `y (m × n) = x (m × k) · wᵀ (+ bias)` through the `gemm` crate's packed kernels — the
/// ones candle's matmul uses, called directly so that every CPU linear layer goes through
/// this module. For many rows they beat the dot-product kernel (`cargo bench -p vla-benches
/// --bench matmul` compares the two and candle's matmul in one run).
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
pub(crate) fn f32_packed_into(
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
pub(crate) struct Strided<P> {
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
pub(crate) unsafe fn gemm_strided(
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

/// Splits y's columns (weight rows) into L2-sized blocks of `weight_bytes`-wide elements and
/// runs `block(y_ptr, n0, n1)` for each on rayon's pool.
fn for_each_column_block(
    y: *mut f32,
    n: usize,
    k: usize,
    weight_bytes: usize,
    block: impl Fn(*mut f32, usize, usize) + Sync,
) {
    let rows = block_rows(n, k, weight_bytes);
    let out = SendPtr(y);
    (0..n.div_ceil(rows)).into_par_iter().for_each(|index| {
        // Moves the whole SendPtr into the closure (a bare field capture would not be Send).
        let out = out;
        let n0 = index * rows;
        block(out.0, n0, (n0 + rows).min(n));
    });
}

/// From this many rows on, bf16 layers run on AMX tiles where the CPU has them: below it the
/// per-call repacking of the weights into tile order costs more than the tiles save.
pub const AMX_MIN_ROWS: usize = 16;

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
    bf16_into(bf16_backend(m), x, w, None, bias, Output::from(y), m, n, k)
}

/// The bf16 kernel for a call of `m` rows: AMX from [`AMX_MIN_ROWS`] rows on where the CPU has
/// it, else the vector kernel.
pub(crate) fn bf16_backend(m: usize) -> Backend {
    match Backend::detect_bf16() {
        Backend::Amx if m < AMX_MIN_ROWS => Backend::detect_bf16_vector(),
        backend => backend,
    }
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
pub(crate) fn bf16_into(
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
    // Asked for tiles the machine does not lend: the vector kernel computes the same sums.
    let backend = match backend {
        Backend::Amx if !amx_available() => Backend::detect_bf16_vector(),
        backend => backend,
    };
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
                    Backend::Avx512 => avx512::block_bf16(&xb, w, out, m, n, k, n0, n1),
                    _ => scalar_block(&xb, w, out, m, n, k, n0, n1, |v: &bf16| v.to_f32()),
                }
            }
        });
    }
    // SAFETY: as in `f32_into`, the first K-slice of every tile stores its sums.
    add_bias(unsafe { y.written() }, bias, n);
}

/// The output of one kernel call: `len` values that the kernel writes, each before it is
/// read, so that a fresh buffer needs no zero-filling first (which cost ~5 % of the bf16
/// chunk: the linear layers' outputs are hundreds of megabytes a prefix pass).
pub(crate) struct Output<'a> {
    ptr: *mut f32,
    len: usize,
    _buffer: std::marker::PhantomData<&'a mut [std::mem::MaybeUninit<f32>]>,
}

impl<'a> Output<'a> {
    pub(crate) fn uninit(y: &'a mut [std::mem::MaybeUninit<f32>]) -> Self {
        Self {
            ptr: y.as_mut_ptr().cast(),
            len: y.len(),
            _buffer: std::marker::PhantomData,
        }
    }

    fn zero(&mut self) {
        // SAFETY: ptr is valid for len writes; 0u32 bits are 0.0f32.
        unsafe { std::ptr::write_bytes(self.ptr, 0, self.len) };
    }

    /// # Safety
    /// Every one of the `len` values has been written.
    unsafe fn written(self) -> &'a mut [f32] {
        std::slice::from_raw_parts_mut(self.ptr, self.len)
    }
}

impl<'a> From<&'a mut [f32]> for Output<'a> {
    fn from(y: &'a mut [f32]) -> Self {
        Self {
            ptr: y.as_mut_ptr(),
            len: y.len(),
            _buffer: std::marker::PhantomData,
        }
    }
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
        if !amx_available() {
            return None;
        }
        #[cfg(target_arch = "x86_64")]
        return Some(Self {
            packed: crate::amx::PackedWeights::new(w, n, k),
        });
        #[cfg(not(target_arch = "x86_64"))]
        return None;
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
        bf16_backend(m),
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

fn amx_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    return crate::amx::available();
    #[cfg(not(target_arch = "x86_64"))]
    return false;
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

/// Rounds activations to bf16 (round to nearest even, as `vcvtne2ps2bf16` and torch do).
pub fn to_bf16(x: &[f32]) -> Vec<bf16> {
    const CHUNK: usize = 1 << 16;
    let mut out = vec![bf16::ZERO; x.len()];
    out.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .for_each(|(o, i)| round_into_bf16(i, o));
    out
}

/// `dst[i] = bf16::from_f32(src[i])` bit for bit (nearest even; NaN stays NaN, made quiet),
/// sixteen at a time where the CPU has AVX-512: the compiler's own version of the scalar
/// rounding was ~5 % of the bf16 chunk.
pub(crate) fn round_into_bf16(src: &[f32], dst: &mut [bf16]) {
    assert_eq!(src.len(), dst.len(), "bf16 rounding of unequal lengths");
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F; the kernel stays within the equal lengths.
        unsafe { avx512::round_into_bf16(src, dst) };
        return;
    }
    for (o, &v) in dst.iter_mut().zip(src) {
        *o = bf16::from_f32(v);
    }
}

fn check(x: usize, w: usize, bias: Option<usize>, y: usize, m: usize, n: usize, k: usize) {
    assert_eq!(x, m * k, "activations are not m × k");
    assert_eq!(w, n * k, "weights are not n × k");
    assert_eq!(y, m * n, "output is not m × n");
    if let Some(b) = bias {
        assert_eq!(b, n, "bias is not n long");
    }
}

fn add_bias(y: &mut [f32], bias: Option<&[f32]>, n: usize) {
    if let Some(bias) = bias {
        for row in y.chunks_exact_mut(n) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
    }
}

/// Portable fallback: the same f32 sums, one output at a time.
#[allow(clippy::too_many_arguments)]
unsafe fn scalar_block<T>(
    x: &[T],
    w: &[T],
    y: *mut f32,
    m: usize,
    n: usize,
    k: usize,
    n0: usize,
    n1: usize,
    to_f32: impl Fn(&T) -> f32,
) {
    for i in 0..m {
        let xr = &x[i * k..(i + 1) * k];
        for j in n0..n1 {
            let wr = &w[j * k..(j + 1) * k];
            let mut acc = 0.0f32;
            for (a, b) in xr.iter().zip(wr) {
                acc += to_f32(a) * to_f32(b);
            }
            *y.add(i * n + j) = acc;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use half::bf16;

    use super::{MR, NR};

    /// See [`super::round_into_bf16`]: `(bits + 0x7fff + lsb) >> 16` is round-to-nearest-even
    /// on the upper half (overflowing to ∞ as it should); NaNs keep their upper half with the
    /// quiet bit set.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn round_into_bf16(src: &[f32], dst: &mut [bf16]) {
        let len = src.len();
        let (src, dst) = (src.as_ptr() as *const i32, dst.as_mut_ptr() as *mut i16);
        let one = _mm512_set1_epi32(1);
        let bias = _mm512_set1_epi32(0x7fff);
        let magnitude = _mm512_set1_epi32(0x7fff_ffff);
        let infinity = _mm512_set1_epi32(0x7f80_0000);
        let quiet = _mm512_set1_epi32(0x40);
        for i in (0..len).step_by(16) {
            let mask: __mmask16 = if len - i >= 16 {
                0xffff
            } else {
                ((1u32 << (len - i)) - 1) as u16
            };
            let bits = _mm512_maskz_loadu_epi32(mask, src.add(i));
            let upper = _mm512_srli_epi32::<16>(bits);
            let lsb = _mm512_and_si512(upper, one);
            let rounded =
                _mm512_srli_epi32::<16>(_mm512_add_epi32(_mm512_add_epi32(bits, bias), lsb));
            let nan = _mm512_cmpgt_epu32_mask(_mm512_and_si512(bits, magnitude), infinity);
            let out = _mm512_mask_blend_epi32(nan, rounded, _mm512_or_si512(upper, quiet));
            _mm512_mask_cvtepi32_storeu_epi16(dst.add(i) as *mut _, mask, out);
        }
    }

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

    macro_rules! dispatch_tile {
        ($kernel:ident, $r:expr, $c:expr, $($args:expr),*) => {
            match ($r, $c) {
                (6, 4) => $kernel::<6, 4>($($args),*),
                (6, 3) => $kernel::<6, 3>($($args),*),
                (6, 2) => $kernel::<6, 2>($($args),*),
                (6, 1) => $kernel::<6, 1>($($args),*),
                (5, 4) => $kernel::<5, 4>($($args),*),
                (5, 3) => $kernel::<5, 3>($($args),*),
                (5, 2) => $kernel::<5, 2>($($args),*),
                (5, 1) => $kernel::<5, 1>($($args),*),
                (4, 4) => $kernel::<4, 4>($($args),*),
                (4, 3) => $kernel::<4, 3>($($args),*),
                (4, 2) => $kernel::<4, 2>($($args),*),
                (4, 1) => $kernel::<4, 1>($($args),*),
                (3, 4) => $kernel::<3, 4>($($args),*),
                (3, 3) => $kernel::<3, 3>($($args),*),
                (3, 2) => $kernel::<3, 2>($($args),*),
                (3, 1) => $kernel::<3, 1>($($args),*),
                (2, 4) => $kernel::<2, 4>($($args),*),
                (2, 3) => $kernel::<2, 3>($($args),*),
                (2, 2) => $kernel::<2, 2>($($args),*),
                (2, 1) => $kernel::<2, 1>($($args),*),
                (1, 4) => $kernel::<1, 4>($($args),*),
                (1, 3) => $kernel::<1, 3>($($args),*),
                (1, 2) => $kernel::<1, 2>($($args),*),
                (1, 1) => $kernel::<1, 1>($($args),*),
                _ => unreachable!("tile larger than {MR} × {NR}"),
            }
        };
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

    /// The blocking both element types share: output columns n0..n1 (weight rows) of every
    /// activation row, K cut into slices of `kc` so that an activation tile stays in L1 while
    /// the block's weight rows (in L2) pass it; the first slice stores its sums, the others
    /// add theirs. A macro rather than a function taking the tile kernel, because the closure
    /// version measured ~20 % slower (the kernel call is no longer inlined per tile shape).
    macro_rules! for_each_tile {
        ($kernel:ident, $x:expr, $w:expr, $y:expr, $m:expr, $n:expr, $k:expr, $n0:expr, $n1:expr, $kc:expr) => {{
            let (x, w, y, m, n, k, kc) = ($x, $w, $y, $m, $n, $k, $kc);
            for k0 in (0..k).step_by(kc) {
                let kl = kc.min(k - k0);
                for i in (0..m).step_by(MR) {
                    let r = MR.min(m - i);
                    for j in ($n0..$n1).step_by(NR) {
                        let c = NR.min($n1 - j);
                        dispatch_tile!(
                            $kernel,
                            r,
                            c,
                            x.add(i * k + k0),
                            w.add(j * k + k0),
                            y.add(i * n + j),
                            kl,
                            k,
                            n,
                            k0 > 0
                        );
                    }
                }
            }
        }};
    }

    /// Output columns n0..n1 (weight rows) of every activation row, f32 weights.
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn block_f32(
        x: &[f32],
        w: &[f32],
        y: *mut f32,
        m: usize,
        n: usize,
        k: usize,
        n0: usize,
        n1: usize,
    ) {
        let (x, w) = (x.as_ptr(), w.as_ptr());
        for_each_tile!(tile_f32, x, w, y, m, n, k, n0, n1, super::KC_BYTES / 4);
    }

    /// The same for bf16 weights (activations already rounded to bf16).
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn block_bf16(
        x: &[bf16],
        w: &[bf16],
        y: *mut f32,
        m: usize,
        n: usize,
        k: usize,
        n0: usize,
        n1: usize,
    ) {
        let (x, w) = (x.as_ptr() as *const u16, w.as_ptr() as *const u16);
        for_each_tile!(tile_bf16, x, w, y, m, n, k, n0, n1, super::KC_BYTES / 2);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift: deterministic values in [-1, 1).
    fn values(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..len)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Straightforward triple loop in f64.
    fn reference(
        x: &[f64],
        w: &[f64],
        bias: Option<&[f32]>,
        m: usize,
        n: usize,
        k: usize,
    ) -> Vec<f64> {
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

    fn max_err(got: &[f32], want: &[f64], k: usize) -> f64 {
        // f32 summation of k products of magnitude ≤ 1 errs by at most ~k·ε·Σ|terms|: scale
        // the tolerance with k. A wrong index or a missed tail errs by O(1).
        let scale = k as f64;
        got.iter()
            .zip(want)
            .map(|(&g, &r)| (g as f64 - r).abs() / scale)
            .fold(0.0, f64::max)
    }

    #[test]
    fn f32_kernels_match_the_triple_loop() {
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
            for backend in [Backend::Scalar, Backend::detect_f32()] {
                let mut y = vec![f32::NAN; m * n];
                matmul_f32_with(backend, &x, &w, Some(&bias), &mut y, m, n, k);
                let err = max_err(&y, &want, k);
                assert!(
                    err < 1e-6,
                    "{backend:?} f32 ({m}, {n}, {k}): scaled error {err}"
                );
            }
            let mut y = vec![f32::NAN; m * n];
            matmul_f32_packed(&x, &w, Some(&bias), &mut y, m, n, k);
            let err = max_err(&y, &want, k);
            assert!(err < 1e-6, "packed f32 ({m}, {n}, {k}): scaled error {err}");
        }
    }

    #[test]
    fn bf16_kernels_match_the_triple_loop_on_rounded_inputs() {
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
            for backend in [
                Backend::Scalar,
                Backend::detect_bf16_vector(),
                Backend::detect_bf16(),
            ] {
                let mut y = vec![f32::NAN; m * n];
                matmul_bf16_with(backend, &x, &w, None, &mut y, m, n, k);
                let err = max_err(&y, &want, k);
                assert!(
                    err < 1e-6,
                    "{backend:?} bf16 ({m}, {n}, {k}): scaled error {err}"
                );
            }
        }
    }

    /// Weights repacked once give the very sums of the per-call repacking — on AMX tiles where
    /// the CPU has them (over several K-chunks, ragged K, one-tile last panels and leftover
    /// columns), and through the ordinary kernels where it has not or the rows are too few.
    #[test]
    fn prepacked_bf16_weights_give_the_same_sums() {
        let amx = AmxWeights::new(&[bf16::ZERO; 16], 1, 16).is_some();
        assert_eq!(amx, Backend::detect_bf16() == Backend::Amx);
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
            let Some(packed) = AmxWeights::new(&w, n, k) else {
                continue;
            };
            let mut got = vec![f32::NAN; m * n];
            matmul_bf16_prepacked(&x, &w, &packed, Some(&bias), &mut got, m, n, k);
            let same = got
                .iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "prepacked ({m}, {n}, {k}) differs");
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
        for len in [0, 1, 15, 16, 17, src.len()] {
            let mut got = vec![bf16::ZERO; len];
            round_into_bf16(&src[..len], &mut got);
            for (g, &v) in got.iter().zip(&src) {
                let want = bf16::from_f32(v);
                assert_eq!(g.to_bits(), want.to_bits(), "{:#010x}", v.to_bits());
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
        for backend in [Backend::Scalar, Backend::detect_f32()] {
            let mut y = vec![f32::NAN; m * n];
            matmul_f32_with(backend, &[], &[], Some(&bias), &mut y, m, n, 0);
            runs.push(("f32", y));
        }
        let mut y = vec![f32::NAN; m * n];
        matmul_f32_packed(&[], &[], Some(&bias), &mut y, m, n, 0);
        runs.push(("f32 packed", y));
        for backend in [
            Backend::Scalar,
            Backend::detect_bf16_vector(),
            Backend::detect_bf16(),
        ] {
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
}
