//! GELU, tanh approximation — the activation of SigLIP's MLP and of Gemma's GeGLU.
//!
//! candle's CPU `gelu` calls libm's `tanhf` once per element; at the prefix's 552 × 16384
//! gate per layer that made the activation a fifth of the bf16 chunk. Here it is evaluated
//! as `x · σ(2u)`, which equals `½x(1 + tanh u)` with `u = √(2/π)(x + 0.044715x³)` but does
//! not cancel for negative x, sixteen lanes at a time with an exp accurate to about one ulp.

use candle_core::{CpuStorage, DType, Result, Storage, Tensor};
use rayon::prelude::*;

const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const CUBIC: f32 = 0.044_715;
/// Elements per rayon task.
const CHUNK: usize = 1 << 14;

/// `gelu_tanh(x)`.
pub fn gelu_tanh(x: &Tensor) -> Result<Tensor> {
    match with_f32(x, |xs| map(x, xs, None)) {
        Some(y) => y,
        None => x.gelu(),
    }
}

/// `gelu_tanh(gate) · up`, in one pass (GeGLU).
pub fn gelu_tanh_mul(gate: &Tensor, up: &Tensor) -> Result<Tensor> {
    if gate.shape() == up.shape() {
        if let Some(y) = with_f32(gate, |g| with_f32(up, |u| map(gate, g, Some(u)))).flatten() {
            return y;
        }
    }
    gate.gelu()? * up
}

/// Runs `f` on the values of a contiguous f32 CPU tensor, in place (no copy); `None` for
/// any other tensor.
fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Option<R> {
    if !t.device().is_cpu() || t.dtype() != DType::F32 {
        return None;
    }
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(CpuStorage::F32(all)) = &*storage else {
        return None;
    };
    let (start, end) = layout.contiguous_offsets()?;
    Some(f(&all[start..end]))
}

fn map(like: &Tensor, x: &[f32], up: Option<&[f32]>) -> Result<Tensor> {
    let mut out = vec![0.0f32; x.len()];
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(i, o)| {
        let at = i * CHUNK;
        let xs = &x[at..at + o.len()];
        let us = up.map(|u| &u[at..at + o.len()]);
        apply(xs, us, o);
    });
    Tensor::from_vec(out, like.shape(), like.device())
}

fn apply(x: &[f32], up: Option<&[f32]>, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F; the kernel reads x/up and writes out within their
        // (equal) lengths.
        unsafe { avx512::apply(x, up, out) };
        return;
    }
    for (i, (o, &v)) in out.iter_mut().zip(x).enumerate() {
        *o = gelu_scalar(v) * up.map_or(1.0, |u| u[i]);
    }
}

/// The scalar form of the same function, for CPUs without AVX-512 and for the tests.
pub fn gelu_scalar(x: f32) -> f32 {
    let u = SQRT_2_OVER_PI * (x + CUBIC * x * x * x);
    x / (1.0 + (-2.0 * u).exp())
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{CUBIC, SQRT_2_OVER_PI};

    /// e^x: x = n·ln2 + r with |r| ≤ ln2/2, e^r by its degree-7 Taylor polynomial (truncation
    /// below 5e-9 relative), 2^n applied by `vscalefps` (overflow → ∞, underflow → 0).
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn exp(x: __m512) -> __m512 {
        const LN2_HI: f32 = 0.693_145_75;
        const LN2_LO: f32 = 1.428_606_8e-6;
        let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm512_mul_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E)),
        );
        let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_HI), x);
        let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_LO), r);
        let mut p = _mm512_set1_ps(1.0 / 5040.0);
        for c in [
            1.0 / 720.0,
            1.0 / 120.0,
            1.0 / 24.0,
            1.0 / 6.0,
            0.5,
            1.0,
            1.0,
        ] {
            p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(c));
        }
        _mm512_scalef_ps(p, n)
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn gelu(x: __m512) -> __m512 {
        let x3 = _mm512_mul_ps(_mm512_mul_ps(x, x), x);
        let u = _mm512_mul_ps(
            _mm512_set1_ps(SQRT_2_OVER_PI),
            _mm512_fmadd_ps(_mm512_set1_ps(CUBIC), x3, x),
        );
        let e = exp(_mm512_mul_ps(_mm512_set1_ps(-2.0), u));
        _mm512_div_ps(x, _mm512_add_ps(_mm512_set1_ps(1.0), e))
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn apply(x: &[f32], up: Option<&[f32]>, out: &mut [f32]) {
        let len = out.len();
        let mut i = 0;
        while i < len {
            let mask: __mmask16 = if len - i >= 16 {
                0xffff
            } else {
                (1u32 << (len - i)) as u16 - 1
            };
            let v = gelu(_mm512_maskz_loadu_ps(mask, x.as_ptr().add(i)));
            let v = match up {
                Some(u) => _mm512_mul_ps(v, _mm512_maskz_loadu_ps(mask, u.as_ptr().add(i))),
                None => v,
            };
            _mm512_mask_storeu_ps(out.as_mut_ptr().add(i), mask, v);
            i += 16;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// ½x(1 + tanh u) in f64, written as x / (1 + e^(−2u)) — the identity 1 + tanh u =
    /// 2 / (1 + e^(−2u)) — because the tanh form rounds to 0 in f64 too for x below about −6.
    /// Where both are representable they agree (checked on the way).
    fn reference(x: f32) -> f64 {
        let x = x as f64;
        let u = (2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x * x * x);
        let sigmoid_form = x / (1.0 + (-2.0 * u).exp());
        if x > -3.0 {
            let tanh_form = 0.5 * x * (1.0 + u.tanh());
            assert!((tanh_form - sigmoid_form).abs() <= 1e-12 * sigmoid_form.abs().max(1e-3));
        }
        sigmoid_form
    }

    fn inputs() -> Vec<f32> {
        let mut xs: Vec<f32> = (-4000..=4000).map(|i| i as f32 / 400.0).collect();
        xs.extend([-60.0, -12.0, 12.0, 60.0, 1e-6, -1e-6, 0.0, 3.0e4, -3.0e4]);
        xs
    }

    #[test]
    fn gelu_matches_the_f64_function() {
        let xs = inputs();
        let t = Tensor::from_vec(xs.clone(), xs.len(), &Device::Cpu).unwrap();
        let got = gelu_tanh(&t).unwrap().to_vec1::<f32>().unwrap();
        for (&x, &g) in xs.iter().zip(&got) {
            let want = reference(x);
            // Relative to the value; where the value is tiny next to x (the far negative
            // tail, where f32 rounding of u alone moves e^(−2u) by ~1e-5 relative), relative
            // to a thousandth of x instead.
            let bound = 1e-6 * want.abs().max(1e-3 * (x as f64).abs());
            assert!(
                (g as f64 - want).abs() <= bound,
                "gelu({x}) = {g}, want {want}"
            );
            assert!(
                (gelu_scalar(x) as f64 - want).abs() <= bound,
                "scalar gelu({x}) = {}, want {want}",
                gelu_scalar(x)
            );
        }
    }

    #[test]
    fn geglu_multiplies_by_up_and_handles_a_ragged_tail() {
        let xs: Vec<f32> = (0..37).map(|i| i as f32 / 5.0 - 3.0).collect();
        let ups: Vec<f32> = (0..37).map(|i| 1.0 + i as f32).collect();
        let gate = Tensor::from_vec(xs.clone(), (1, 37), &Device::Cpu).unwrap();
        let up = Tensor::from_vec(ups.clone(), (1, 37), &Device::Cpu).unwrap();
        let got = gelu_tanh_mul(&gate, &up)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(got.len(), 37);
        for i in 0..37 {
            let want = reference(xs[i]) * ups[i] as f64;
            assert!(
                (got[i] as f64 - want).abs() <= 1e-6 * want.abs() + 1e-30,
                "element {i}: {} vs {want}",
                got[i]
            );
        }
    }

    #[test]
    fn strided_input_falls_back_to_candle() {
        let t = Tensor::arange(0f32, 12.0, &Device::Cpu)
            .unwrap()
            .reshape((3, 4))
            .unwrap()
            .t()
            .unwrap();
        let got = gelu_tanh(&t).unwrap().to_vec2::<f32>().unwrap();
        let want = t.gelu().unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(got, want);
    }
}
