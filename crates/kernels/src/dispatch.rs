//! Which kernel a call runs on this CPU, detected at run time and capped by `VLA_CPU`.
//!
//! * f32 weights: AVX-512F dot-product tiles for few rows; otherwise a portable scalar kernel
//!   that computes the same sums;
//! * bf16 weights: AMX tiles (`tdpbf16ps`) from [`AMX_MIN_ROWS`] rows on where the CPU and OS
//!   lend them, else AVX512-BF16 `vdpbf16ps` dot products, else AVX-512F tiles that widen the
//!   bf16 values to f32 in registers (f32's arithmetic, half its memory traffic), else the
//!   scalar kernel.
//!
//! `VLA_CPU` caps the choice below what the CPU offers (see [`crate::cpu`]), so every path can
//! be run and tested on one machine.

use crate::cpu::{amx, avx512, avx512_bf16};

/// Which kernel a matmul call runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// AMX tiles (`tdpbf16ps`), bf16 only.
    Amx,
    /// AVX512-BF16 `vdpbf16ps` dot products, bf16 only.
    Avx512Bf16,
    /// AVX-512F f32 FMAs; bf16 values are widened to f32 in registers.
    Avx512,
    Scalar,
}

/// From this many rows on, bf16 layers run on AMX tiles where the CPU has them: below it the
/// per-call repacking of the weights into tile order costs more than the tiles save.
pub const AMX_MIN_ROWS: usize = 16;

impl Backend {
    /// The f32 kernel: AVX-512F when the CPU has it.
    pub fn detect_f32() -> Self {
        if avx512() {
            Backend::Avx512
        } else {
            Backend::Scalar
        }
    }

    /// The bf16 kernel: AMX tiles when the CPU and OS allow them, else the vector kernel.
    pub fn detect_bf16() -> Self {
        if amx() {
            return Backend::Amx;
        }
        Self::detect_bf16_vector()
    }

    /// The bf16 vector kernel, leaving AMX aside: for calls with too few rows for tiles.
    pub fn detect_bf16_vector() -> Self {
        if avx512_bf16() {
            Backend::Avx512Bf16
        } else {
            Self::detect_f32()
        }
    }

    /// The bf16 kernel for a call of `m` rows: AMX from [`AMX_MIN_ROWS`] rows on where the CPU
    /// has it, else the vector kernel.
    pub fn for_bf16_rows(m: usize) -> Self {
        match Self::detect_bf16() {
            Backend::Amx if m < AMX_MIN_ROWS => Self::detect_bf16_vector(),
            backend => backend,
        }
    }

    /// This kernel if the machine can run it (and `VLA_CPU` allows it), else the next one
    /// down that computes the same sums: a caller's explicit choice never meets an
    /// instruction the CPU lacks.
    pub fn usable(self) -> Self {
        match self {
            Backend::Amx if !amx() => Self::detect_bf16_vector(),
            Backend::Avx512Bf16 if !avx512_bf16() => Self::detect_f32(),
            Backend::Avx512 if !avx512() => Backend::Scalar,
            backend => backend,
        }
    }

    /// The kernels this machine can run for bf16 weights, slowest first (for tests and benches).
    pub fn available_bf16() -> Vec<Self> {
        let mut all = vec![Backend::Scalar];
        if avx512() {
            all.push(Backend::Avx512);
        }
        if avx512_bf16() {
            all.push(Backend::Avx512Bf16);
        }
        if amx() {
            all.push(Backend::Amx);
        }
        all
    }
}

/// Threads the kernels (and candle's own GEMM) split work over: rayon's global pool.
pub fn threads() -> usize {
    rayon::current_num_threads()
}

/// The kernel the linear layers run for f32 or bf16 weights on this CPU, for reports.
pub fn kernel_name(bf16_weights: bool) -> &'static str {
    let backend = if bf16_weights {
        Backend::detect_bf16()
    } else {
        Backend::detect_f32()
    };
    match (bf16_weights, backend) {
        (_, Backend::Amx) => "amx-bf16-tdpbf16ps",
        (_, Backend::Avx512Bf16) => "avx512bf16-vdpbf16ps",
        (false, Backend::Avx512) => "avx512f-fma",
        (true, Backend::Avx512) => "avx512f-fma-bf16-widened",
        (false, Backend::Scalar) => "scalar-f32",
        (true, Backend::Scalar) => "scalar-bf16",
    }
}
