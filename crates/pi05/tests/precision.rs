//! `--precision`: the names it takes, and the choice `auto` makes on every kernel level.

use vla_core::{cpu_level, CpuLevel, Precision};

const EVERY_LEVEL: [CpuLevel; 6] = [
    CpuLevel::Scalar,
    CpuLevel::Neon,
    CpuLevel::Avx2,
    CpuLevel::Avx512,
    CpuLevel::Avx512Bf16,
    CpuLevel::Amx,
];

#[test]
fn precision_names_parse_and_a_wrong_one_says_which_exist() {
    for (name, want) in [
        ("f32", Precision::F32),
        ("float32", Precision::F32),
        ("bf16", Precision::Bf16),
        ("bfloat16", Precision::Bf16),
    ] {
        assert_eq!(name.parse::<Precision>(), Ok(want), "{name}");
    }
    assert_eq!(
        "auto".parse::<Precision>(),
        Ok(Precision::for_cpu(cpu_level()))
    );
    let err = "fp8".parse::<Precision>().unwrap_err();
    assert!(
        err.contains("`fp8`") && err.contains("f32, bf16 or auto"),
        "{err}"
    );
}

/// bf16 where a bf16 kernel is at least as fast as f32's (AMX, AVX512-BF16, AVX-512F widened,
/// AVX2 since its many-row bf16 products widen while packing), f32 on the scalar kernel and on
/// NEON (its widened kernel never measured).
#[test]
fn auto_picks_bf16_exactly_where_its_kernels_keep_up_with_f32() {
    let picks: Vec<Precision> = EVERY_LEVEL.iter().map(|&l| Precision::for_cpu(l)).collect();
    use Precision::{Bf16, F32};
    assert_eq!(picks, [F32, F32, Bf16, Bf16, Bf16, Bf16]);
    for level in EVERY_LEVEL {
        assert!(Precision::F32.keeps_up_with_f32(level));
        assert!(Precision::F32.slowdown_warning(level).is_none());
    }
}

/// Only bf16 on the scalar kernel is known to be slower than f32, so only it is warned about,
/// in one line that names the way out.
#[test]
fn bf16_warns_only_where_it_is_measured_slower() {
    for level in EVERY_LEVEL {
        let warning = Precision::Bf16.slowdown_warning(level);
        let slower = level == CpuLevel::Scalar;
        assert_eq!(warning.is_some(), slower, "{level:?}");
        if let Some(w) = warning {
            assert_eq!(w.lines().count(), 1, "{w}");
            assert!(w.contains("--precision f32 or auto"), "{w}");
        }
    }
}
