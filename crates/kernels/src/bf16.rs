//! Activations rounded to bf16 as torch and `vcvtne2ps2bf16` round them: to nearest, ties
//! to even, NaN kept NaN (made quiet).

use half::bf16;
use rayon::prelude::*;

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
/// rounding is several times slower.
pub fn round_into_bf16(src: &[f32], dst: &mut [bf16]) {
    assert_eq!(src.len(), dst.len(), "bf16 rounding of unequal lengths");
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::avx512() {
        // SAFETY: the CPU has AVX-512F; the kernel stays within the equal lengths.
        unsafe { avx512::round_into_bf16(src, dst) };
        return;
    }
    for (o, &v) in dst.iter_mut().zip(src) {
        *o = bf16::from_f32(v);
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
