//! How weights are held and multiplied, and which is faster on this CPU.

use candle_core::DType;
use vla_backbone::{cpu_level, CpuLevel};

/// How weights are held and multiplied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// Every weight converted to f32: the parity mode, matching lerobot in float32.
    F32,
    /// Weights kept in bf16, activations in f32 between layers.
    Bf16,
}

impl Precision {
    pub fn weight_dtype(self) -> DType {
        match self {
            Precision::F32 => DType::F32,
            Precision::Bf16 => DType::BF16,
        }
    }
}

impl Precision {
    /// The faster of the two on a CPU whose kernels run at `level` (see
    /// [`Precision::keeps_up_with_f32`]): bf16 wherever a bf16 kernel is at least as fast as
    /// f32, otherwise f32. This is `--precision auto`; it is about speed and memory (bf16 holds
    /// half the bytes), not parity, which needs f32.
    pub fn for_cpu(level: CpuLevel) -> Self {
        if Precision::Bf16.keeps_up_with_f32(level) {
            Precision::Bf16
        } else {
            Precision::F32
        }
    }

    /// Whether this precision's kernels are at least as fast as f32's at `level`. bf16 is,
    /// measured, on AMX tiles, AVX512-BF16 and the AVX-512F FMAs on widened bf16 values
    /// (docs/speed.md), and on AVX2 since its many-row products widen bf16 while packing
    /// (a whole full-size π0.5 chunk on a 2-core AMD EPYC, docs/speed.md; widening in a separate pass
    /// had made it 3–4 % slower than f32). Not on the scalar kernel, which converts every
    /// value in its inner loop; and NEON, never run, stays with f32.
    pub fn keeps_up_with_f32(self, level: CpuLevel) -> bool {
        match self {
            Precision::F32 => true,
            Precision::Bf16 => matches!(
                level,
                CpuLevel::Avx2 | CpuLevel::Avx512 | CpuLevel::Avx512Bf16 | CpuLevel::Amx
            ),
        }
    }

    /// A one-line warning when this precision is known to run slower than f32 at `level`
    /// (bf16 on the scalar kernel), for the command line to print once.
    pub fn slowdown_warning(self, level: CpuLevel) -> Option<String> {
        if self != Precision::Bf16 {
            return None;
        }
        match level {
            CpuLevel::Scalar => Some(
                "bf16 runs the scalar kernel here (no vector kernel on this CPU, or VLA_CPU caps \
                 them), slower than f32: --precision f32 or auto is faster"
                    .to_string(),
            ),
            _ => None,
        }
    }
}

/// `f32` / `float32`, `bf16` / `bfloat16`, or `auto`: [`Precision::for_cpu`] of this machine's
/// kernel level (`VLA_CPU` cap included), decided when parsed.
impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "f32" | "float32" => Ok(Precision::F32),
            "bf16" | "bfloat16" => Ok(Precision::Bf16),
            "auto" => Ok(Precision::for_cpu(cpu_level())),
            _ => Err(format!("unknown precision `{s}` (use f32, bf16 or auto)")),
        }
    }
}
