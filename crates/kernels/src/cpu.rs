//! What this CPU offers the kernels, detected once, capped by `VLA_CPU`.
//!
//! `VLA_CPU=scalar|neon|avx2|avx512|avx512bf16|amx` caps the kernels below what the CPU offers,
//! so every path can be run and tested on one machine (`VLA_NO_AMX=1` caps at `avx512bf16`).
//! The matmul dispatch and the element-wise kernels (GELU, softmax, bf16 rounding) all ask here.
//!
//! The levels are one ladder for both architectures: on aarch64 only `scalar` turns NEON off
//! (every level from `neon` up allows it), on x86-64 `neon` allows no more than `scalar`.

use std::sync::OnceLock;

/// The instruction-set levels `VLA_CPU` names, lowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum CpuLevel {
    Scalar,
    /// aarch64 Advanced SIMD (every aarch64 CPU has it).
    Neon,
    /// x86-64 AVX2 with FMA (Haswell and later, AMD Zen).
    Avx2,
    Avx512,
    Avx512Bf16,
    Amx,
}

impl CpuLevel {
    pub const NAMES: &'static str = "scalar, neon, avx2, avx512, avx512bf16, amx";

    pub fn parse(name: &str) -> Option<Self> {
        Some(match name.trim().to_ascii_lowercase().as_str() {
            "scalar" => Self::Scalar,
            "neon" => Self::Neon,
            "avx2" => Self::Avx2,
            "avx512" => Self::Avx512,
            "avx512bf16" => Self::Avx512Bf16,
            "amx" => Self::Amx,
            _ => return None,
        })
    }
}

/// The cap `VLA_CPU` sets (`Err` with the bad value if it names no level); no cap when unset.
pub fn cpu_cap() -> Result<CpuLevel, String> {
    cap_setting().clone()
}

/// `VLA_CPU` (and `VLA_NO_AMX`), read once.
fn cap_setting() -> &'static Result<CpuLevel, String> {
    static CAP: OnceLock<Result<CpuLevel, String>> = OnceLock::new();
    CAP.get_or_init(|| {
        let no_amx = std::env::var_os("VLA_NO_AMX").is_some();
        let level = match std::env::var("VLA_CPU") {
            Err(std::env::VarError::NotPresent) => CpuLevel::Amx,
            Ok(name) => CpuLevel::parse(&name).ok_or_else(|| {
                format!(
                    "VLA_CPU={name} names no kernel level (expected one of {})",
                    CpuLevel::NAMES
                )
            })?,
            Err(std::env::VarError::NotUnicode(name)) => {
                return Err(format!("VLA_CPU={name:?} is not text"));
            }
        };
        Ok(if no_amx {
            level.min(CpuLevel::Avx512Bf16)
        } else {
            level
        })
    })
}

/// The highest level kernels may use: an unreadable `VLA_CPU` caps nothing (the `vla` binary
/// refuses it at start-up).
fn cap() -> CpuLevel {
    *cap_setting().as_ref().unwrap_or(&CpuLevel::Amx)
}

/// The highest vector level (scalar, NEON, AVX2 + FMA, AVX-512F with BW and VL, AVX512-BF16)
/// this CPU offers within the cap, found once: the kernels ask on every call.
fn vector_level() -> CpuLevel {
    static LEVEL: OnceLock<CpuLevel> = OnceLock::new();
    *LEVEL.get_or_init(|| match detected_level().min(cap()) {
        // The other architecture's level: the highest of this one's below it.
        CpuLevel::Neon if cfg!(not(target_arch = "aarch64")) => CpuLevel::Scalar,
        level => level,
    })
}

/// The highest vector level this CPU offers (AMX aside, which [`amx`] asks the OS for).
#[cfg(target_arch = "x86_64")]
fn detected_level() -> CpuLevel {
    use std::arch::is_x86_feature_detected as has;
    if has!("avx512f") && has!("avx512bw") && has!("avx512vl") && has!("avx512dq") {
        if has!("avx512bf16") {
            CpuLevel::Avx512Bf16
        } else {
            CpuLevel::Avx512
        }
    } else if has!("avx2") && has!("fma") {
        CpuLevel::Avx2
    } else {
        CpuLevel::Scalar
    }
}

#[cfg(target_arch = "aarch64")]
fn detected_level() -> CpuLevel {
    if std::arch::is_aarch64_feature_detected!("neon") {
        CpuLevel::Neon
    } else {
        CpuLevel::Scalar
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn detected_level() -> CpuLevel {
    CpuLevel::Scalar
}

/// The level the kernels run at: the highest this CPU (and, for AMX, the OS) offers within the
/// `VLA_CPU` cap.
pub fn level() -> CpuLevel {
    if amx() {
        CpuLevel::Amx
    } else {
        vector_level()
    }
}

/// AVX2 with FMA on this CPU, allowed (every AVX-512 level includes it).
pub(crate) fn avx2() -> bool {
    cfg!(target_arch = "x86_64") && vector_level() >= CpuLevel::Avx2
}

/// NEON on this aarch64 CPU, allowed.
pub(crate) fn neon() -> bool {
    cfg!(target_arch = "aarch64") && vector_level() >= CpuLevel::Neon
}

/// AVX-512F (with BW, VL and DQ, which the tiles, the bf16 widening and rounding use) on this
/// CPU, allowed.
pub(crate) fn avx512() -> bool {
    vector_level() >= CpuLevel::Avx512
}

/// AVX512-BF16 `vdpbf16ps` on this CPU, allowed.
pub(crate) fn avx512_bf16() -> bool {
    vector_level() >= CpuLevel::Avx512Bf16
}

/// AMX bf16 tiles, lent to this process by the OS, allowed by the cap.
pub(crate) fn amx() -> bool {
    #[cfg(target_arch = "x86_64")]
    return cap() >= CpuLevel::Amx && amx_tiles::available();
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}

/// The CPUID flags AMX-BF16 and AMX-TILE, whatever the cap and the OS (for the tests' reports).
#[cfg(all(target_arch = "x86_64", any(test, feature = "test-support")))]
pub(crate) fn amx_flags() -> (bool, bool) {
    amx_tiles::flags()
}

/// Whether this CPU and OS lend the process AMX bf16 tiles, whatever the cap.
#[cfg(all(target_arch = "x86_64", any(test, feature = "test-support")))]
pub(crate) fn amx_offered() -> bool {
    amx_tiles::available()
}

#[cfg(target_arch = "x86_64")]
mod amx_tiles {
    use std::arch::x86_64::{__cpuid, __cpuid_count};
    use std::sync::OnceLock;

    /// Whether this CPU and kernel let the process use AMX bf16 tiles. Asks Linux for the tile
    /// state the first time.
    pub(super) fn available() -> bool {
        static AVAILABLE: OnceLock<bool> = OnceLock::new();
        *AVAILABLE.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && cpu_has_amx_bf16()
                && request_tile_state()
        })
    }

    fn cpu_has_amx_bf16() -> bool {
        let (bf16, tile) = flags();
        bf16 && tile
    }

    /// CPUID leaf 7, sub-leaf 0: EDX bit 22 is AMX-BF16, bit 24 AMX-TILE.
    pub(super) fn flags() -> (bool, bool) {
        #[allow(unused_unsafe)]
        let (max_leaf, leaf7) = unsafe { (__cpuid(0).eax, __cpuid_count(7, 0)) };
        let bit = |b: u32| max_leaf >= 7 && leaf7.edx & (1 << b) != 0;
        (bit(22), bit(24))
    }

    #[cfg(target_os = "linux")]
    fn request_tile_state() -> bool {
        const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
        const XFEATURE_XTILEDATA: libc::c_long = 18;
        // SAFETY: arch_prctl with these arguments only changes which register state the kernel
        // saves for this process; it reads and writes no memory of ours.
        unsafe {
            libc::syscall(
                libc::SYS_arch_prctl,
                ARCH_REQ_XCOMP_PERM,
                XFEATURE_XTILEDATA,
            ) == 0
        }
    }

    #[cfg(not(target_os = "linux"))]
    fn request_tile_state() -> bool {
        false
    }
}
