//! Which kernel a call runs on this CPU, detected at run time.
//!
//! * f32 weights: AVX-512F dot-product tiles for few rows; otherwise a portable scalar kernel
//!   that computes the same sums;
//! * bf16 weights: AMX tiles (`tdpbf16ps`) from [`AMX_MIN_ROWS`] rows on where the CPU and OS
//!   lend them, else AVX-512F + AVX512-BF16 (`vdpbf16ps`), else the scalar kernel.

/// Which kernel a matmul call runs on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// AMX tiles (`tdpbf16ps`), bf16 only.
    Amx,
    Avx512,
    Scalar,
}

/// From this many rows on, bf16 layers run on AMX tiles where the CPU has them: below it the
/// per-call repacking of the weights into tile order costs more than the tiles save.
pub const AMX_MIN_ROWS: usize = 16;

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

    /// The bf16 kernel for a call of `m` rows: AMX from [`AMX_MIN_ROWS`] rows on where the CPU
    /// has it, else the vector kernel.
    pub fn for_bf16_rows(m: usize) -> Self {
        match Self::detect_bf16() {
            Backend::Amx if m < AMX_MIN_ROWS => Self::detect_bf16_vector(),
            backend => backend,
        }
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

/// Whether this CPU and OS lend AMX bf16 tiles to the process (`VLA_NO_AMX` turns them off).
pub(crate) fn amx_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    return crate::amx::available();
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}
