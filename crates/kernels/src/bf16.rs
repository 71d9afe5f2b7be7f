//! Activations rounded to bf16 as torch and `vcvtne2ps2bf16` round them: to nearest, ties
//! to even, NaN kept NaN (made quiet).

use half::bf16;
use rayon::prelude::*;

use crate::cpu::CpuLevel;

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
/// sixteen (AVX-512) or eight (AVX2) at a time where the CPU has them: the compiler's own
/// version of the scalar rounding is several times slower.
pub fn round_into_bf16(src: &[f32], dst: &mut [bf16]) {
    round_into_bf16_at(crate::cpu::level(), src, dst)
}

/// [`round_into_bf16`] on the kernel for `level`, or the best one below it this CPU has (the
/// tests run each).
pub(crate) fn round_into_bf16_at(level: CpuLevel, src: &[f32], dst: &mut [bf16]) {
    assert_eq!(src.len(), dst.len(), "bf16 rounding of unequal lengths");
    #[cfg(target_arch = "x86_64")]
    {
        if level >= CpuLevel::Avx512 && crate::cpu::avx512() {
            // SAFETY: the CPU has AVX-512F; the kernel stays within the equal lengths.
            unsafe { avx512::round_into_bf16(src, dst) };
            return;
        }
        if level >= CpuLevel::Avx2 && crate::cpu::avx2() {
            let whole = src.len() / 8 * 8;
            // SAFETY: the CPU has AVX2; the kernel reads and writes the first `whole` values.
            unsafe { avx2::round_into_bf16(&src[..whole], &mut dst[..whole]) };
            round_scalar(&src[whole..], &mut dst[whole..]);
            return;
        }
    }
    let _ = level;
    round_scalar(src, dst);
}

fn round_scalar(src: &[f32], dst: &mut [bf16]) {
    for (o, &v) in dst.iter_mut().zip(src) {
        *o = bf16::from_f32(v);
    }
}

/// The same rounding eight at a time: see `avx512::round_into_bf16` for the arithmetic.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use half::bf16;

    /// # Safety
    /// The CPU has AVX2; `src` and `dst` are equally long, a multiple of 8.
    #[target_feature(enable = "avx2")]
    pub unsafe fn round_into_bf16(src: &[f32], dst: &mut [bf16]) {
        let (s, d) = (
            src.as_ptr() as *const __m256i,
            dst.as_mut_ptr() as *mut __m128i,
        );
        let one = _mm256_set1_epi32(1);
        let bias = _mm256_set1_epi32(0x7fff);
        let magnitude = _mm256_set1_epi32(0x7fff_ffff);
        let infinity = _mm256_set1_epi32(0x7f80_0000);
        let quiet = _mm256_set1_epi32(0x40);
        for i in 0..src.len() / 8 {
            let bits = _mm256_loadu_si256(s.add(i));
            let upper = _mm256_srli_epi32::<16>(bits);
            let lsb = _mm256_and_si256(upper, one);
            let rounded =
                _mm256_srli_epi32::<16>(_mm256_add_epi32(_mm256_add_epi32(bits, bias), lsb));
            // Both sides are below 2^31, so the signed comparison is the unsigned one.
            let nan = _mm256_cmpgt_epi32(_mm256_and_si256(bits, magnitude), infinity);
            let out = _mm256_blendv_epi8(rounded, _mm256_or_si256(upper, quiet), nan);
            // Pack the eight 16-bit results (per 128-bit lane), then join the two lanes.
            let packed = _mm256_permute4x64_epi64::<0b1000>(_mm256_packus_epi32(out, out));
            _mm_storeu_si128(d.add(i), _mm256_castsi256_si128(packed));
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use half::bf16;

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
}
