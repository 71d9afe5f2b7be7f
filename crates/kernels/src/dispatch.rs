//! Which kernel a call runs on this CPU, detected at run time and capped by `VLA_CPU`.
//!
//! * f32 weights: dot-product tiles for few rows — AVX-512F, else AVX2 + FMA, else NEON —
//!   otherwise a portable scalar kernel that computes the same sums;
//! * bf16 weights: AMX tiles (`tdpbf16ps`) from [`AMX_MIN_ROWS`] rows on where the CPU and OS
//!   lend them, else AVX512-BF16 `vdpbf16ps` dot products, else the f32 kernel's tiles with
//!   the bf16 values widened to f32 in registers (f32's arithmetic, half its memory traffic),
//!   else the scalar kernel.
//!
//! `VLA_CPU` caps the choice below what the CPU offers (see [`crate::cpu`]), so every path can
//! be run and tested on one machine.

use crate::cpu::{amx, avx2, avx512, avx512_bf16, neon};

/// Which kernel a matmul call runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// AMX tiles (`tdpbf16ps`), bf16 only.
    Amx,
    /// AVX512-BF16 `vdpbf16ps` dot products, bf16 only.
    Avx512Bf16,
    /// AVX-512F f32 FMAs; bf16 values are widened to f32 in registers.
    Avx512,
    /// AVX2 f32 FMAs (8 lanes); bf16 values are widened to f32 in registers.
    Avx2,
    /// aarch64 NEON f32 FMAs (4 lanes); bf16 values are widened to f32 in registers.
    Neon,
    Scalar,
}

/// From this many rows on, bf16 layers run on AMX tiles where the CPU has them: below it the
/// per-call repacking of the weights into tile order costs more than the tiles save.
pub const AMX_MIN_ROWS: usize = 16;

impl Backend {
    /// The f32 kernel: the widest vector tiles the CPU has.
    pub fn detect_f32() -> Self {
        if avx512() {
            Backend::Avx512
        } else if avx2() {
            Backend::Avx2
        } else if neon() {
            Backend::Neon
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

    /// Whether this machine can run this kernel and `VLA_CPU` allows it.
    fn runs_here(self) -> bool {
        match self {
            Backend::Amx => amx(),
            Backend::Avx512Bf16 => avx512_bf16(),
            Backend::Avx512 => avx512(),
            Backend::Avx2 => avx2(),
            Backend::Neon => neon(),
            Backend::Scalar => true,
        }
    }

    /// This kernel if the machine can run it (and `VLA_CPU` allows it), else the best one
    /// it can that computes the same sums: a caller's explicit choice never meets an
    /// instruction the CPU lacks.
    pub fn usable(self) -> Self {
        match self {
            backend if backend.runs_here() => backend,
            Backend::Amx => Self::detect_bf16_vector(),
            _ => Self::detect_f32(),
        }
    }

    /// The kernels this machine can run for f32 weights, slowest first (for tests and benches).
    pub fn available_f32() -> Vec<Self> {
        [
            Backend::Scalar,
            Backend::Neon,
            Backend::Avx2,
            Backend::Avx512,
        ]
        .into_iter()
        .filter(|b| b.runs_here())
        .collect()
    }

    /// The kernels this machine can run for bf16 weights, slowest first (for tests and benches).
    pub fn available_bf16() -> Vec<Self> {
        let mut all = Self::available_f32();
        all.extend(
            [Backend::Avx512Bf16, Backend::Amx]
                .into_iter()
                .filter(|b| b.runs_here()),
        );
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
    kernel_name_for(backend, bf16_weights)
}

/// The name [`kernel_name`] gives `backend`'s kernel for f32 or bf16 weights.
pub fn kernel_name_for(backend: Backend, bf16_weights: bool) -> &'static str {
    match (bf16_weights, backend) {
        (_, Backend::Amx) => "amx-bf16-tdpbf16ps",
        (_, Backend::Avx512Bf16) => "avx512bf16-vdpbf16ps",
        (false, Backend::Avx512) => "avx512f-fma",
        (true, Backend::Avx512) => "avx512f-fma-bf16-widened",
        (false, Backend::Avx2) => "avx2-fma",
        (true, Backend::Avx2) => "avx2-fma-bf16-widened",
        (false, Backend::Neon) => "neon-fma",
        (true, Backend::Neon) => "neon-fma-bf16-widened",
        (false, Backend::Scalar) => "scalar-f32",
        (true, Backend::Scalar) => "scalar-bf16",
    }
}
