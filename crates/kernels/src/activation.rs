//! The two element-wise exponentials of the models: GELU (tanh approximation) — the
//! activation of SigLIP's MLP and of Gemma's GeGLU — and the attention softmax.
//!
//! libm's `tanhf` once per element (candle's CPU `gelu`) made the activation a large share of
//! the bf16 chunk. Here it is evaluated as `x · σ(2u)`, which equals `½x(1 + tanh u)` with
//! `u = √(2/π)(x + 0.044715x³)` but does not cancel for negative x, sixteen lanes at a time
//! with an exp accurate to about one ulp. The softmax uses the same exp, fused with the
//! attention's score scaling.

use rayon::prelude::*;
use std::mem::MaybeUninit;

const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const CUBIC: f32 = 0.044_715;
/// Elements per rayon task.
const CHUNK: usize = 1 << 14;

/// `out[i] = gelu_tanh(x[i]) · up[i]` (`up` absent: 1), every element of `out` written, in
/// parallel; `x`, `up` and `out` are equally long.
pub fn gelu_tanh_into(x: &[f32], up: Option<&[f32]>, out: &mut [MaybeUninit<f32>]) {
    assert_eq!(
        x.len(),
        out.len(),
        "GELU input and output of unequal lengths"
    );
    if let Some(up) = up {
        assert_eq!(up.len(), x.len(), "GeGLU gate and up of unequal lengths");
    }
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(i, o)| {
        let at = i * CHUNK;
        let xs = &x[at..at + o.len()];
        let us = up.map(|u| &u[at..at + o.len()]);
        apply(xs, us, o);
    });
}

/// `gelu_tanh(x[i]) · up[i]` into a new vector (see [`gelu_tanh_into`]).
pub fn gelu_tanh(x: &[f32], up: Option<&[f32]>) -> Vec<f32> {
    let mut out: Vec<f32> = Vec::with_capacity(x.len());
    gelu_tanh_into(x, up, &mut out.spare_capacity_mut()[..x.len()]);
    // SAFETY: gelu_tanh_into wrote all x.len() values.
    unsafe { out.set_len(x.len()) };
    out
}

/// Writes every element of `out` (as long as x and up).
fn apply(x: &[f32], up: Option<&[f32]>, out: &mut [MaybeUninit<f32>]) {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::avx512() {
        // SAFETY: the CPU has AVX-512F; the kernel reads x/up and writes out within their
        // (equal) lengths.
        unsafe { avx512::apply(x, up, out.as_mut_ptr().cast(), out.len()) };
        return;
    }
    for (i, (o, &v)) in out.iter_mut().zip(x).enumerate() {
        o.write(gelu_scalar(v) * up.map_or(1.0, |u| u[i]));
    }
}

/// `softmax(scale · row)` of each `cols`-long row of `values`, in place, as candle's
/// `softmax_last_dim` of the scaled scores computes it: the product rounded to f32, then
/// `e^(t − max t)` over the row's f32 sum.
pub fn softmax_rows_scaled(values: &mut [f32], cols: usize, scale: f32) {
    if cols == 0 {
        return;
    }
    let rows_per_task = (CHUNK / cols).max(1);
    values
        .par_chunks_mut(rows_per_task * cols)
        .for_each(|rows| {
            for row in rows.chunks_exact_mut(cols) {
                #[cfg(target_arch = "x86_64")]
                if crate::cpu::avx512() {
                    // SAFETY: the CPU has AVX-512F; the kernel stays within `row`.
                    unsafe { avx512::softmax_scaled(row, scale) };
                    continue;
                }
                softmax_scaled_scalar(row, scale);
            }
        });
}

fn softmax_scaled_scalar(row: &mut [f32], scale: f32) {
    let mut max = f32::NEG_INFINITY;
    for v in row.iter_mut() {
        *v *= scale;
        max = max.max(*v);
    }
    let mut sum = 0.0f32;
    for v in row.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    for v in row.iter_mut() {
        *v /= sum;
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

    fn tail_mask(remaining: usize) -> __mmask16 {
        if remaining >= 16 {
            0xffff
        } else {
            (1u32 << remaining) as u16 - 1
        }
    }

    /// One row of [`super::softmax_rows_scaled`]: scale and max, exp and sum, divide.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn softmax_scaled(row: &mut [f32], scale: f32) {
        let (len, ptr) = (row.len(), row.as_mut_ptr());
        let scale = _mm512_set1_ps(scale);
        let mut max = _mm512_set1_ps(f32::NEG_INFINITY);
        for i in (0..len).step_by(16) {
            let mask = tail_mask(len - i);
            let t = _mm512_mul_ps(_mm512_maskz_loadu_ps(mask, ptr.add(i)), scale);
            _mm512_mask_storeu_ps(ptr.add(i), mask, t);
            max = _mm512_mask_max_ps(max, mask, max, t);
        }
        let max = _mm512_set1_ps(_mm512_reduce_max_ps(max));
        let mut sum = _mm512_setzero_ps();
        for i in (0..len).step_by(16) {
            let mask = tail_mask(len - i);
            let e = exp(_mm512_sub_ps(_mm512_maskz_loadu_ps(mask, ptr.add(i)), max));
            _mm512_mask_storeu_ps(ptr.add(i), mask, e);
            sum = _mm512_mask_add_ps(sum, mask, sum, e);
        }
        let sum = _mm512_set1_ps(_mm512_reduce_add_ps(sum));
        for i in (0..len).step_by(16) {
            let mask = tail_mask(len - i);
            let e = _mm512_maskz_loadu_ps(mask, ptr.add(i));
            _mm512_mask_storeu_ps(ptr.add(i), mask, _mm512_div_ps(e, sum));
        }
    }

    /// `out` must be valid for `len` writes; `x` (and `up`) hold at least `len` values.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn apply(x: &[f32], up: Option<&[f32]>, out: *mut f32, len: usize) {
        let mut i = 0;
        while i < len {
            let mask = tail_mask(len - i);
            let v = gelu(_mm512_maskz_loadu_ps(mask, x.as_ptr().add(i)));
            let v = match up {
                Some(u) => _mm512_mul_ps(v, _mm512_maskz_loadu_ps(mask, u.as_ptr().add(i))),
                None => v,
            };
            _mm512_mask_storeu_ps(out.add(i), mask, v);
            i += 16;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let got = gelu_tanh(&xs, None);
        assert_eq!(got.len(), xs.len());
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
        let got = gelu_tanh(&xs, Some(&ups));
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

    /// Scaled softmax against the f64 function, over row lengths with and without a ragged
    /// 16-lane tail, large scores included (the max subtraction keeps them finite).
    #[test]
    fn softmax_matches_the_f64_function() {
        for cols in [1, 7, 16, 50, 602] {
            let rows = 3;
            let mut values: Vec<f32> = (0..rows * cols)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) * if i % 5 == 0 { 9.0 } else { 0.7 })
                .collect();
            let input = values.clone();
            softmax_rows_scaled(&mut values, cols, 0.3);
            for (got, row) in values.chunks_exact(cols).zip(input.chunks_exact(cols)) {
                let t: Vec<f64> = row.iter().map(|&v| (v * 0.3) as f64).collect();
                let max = t.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let sum: f64 = t.iter().map(|v| (v - max).exp()).sum();
                for (&g, v) in got.iter().zip(&t) {
                    let want = (v - max).exp() / sum;
                    assert!(
                        (g as f64 - want).abs() <= 2e-6 * want + 1e-30,
                        "{g} vs {want}"
                    );
                }
                let mut scalar = row.to_vec();
                softmax_scaled_scalar(&mut scalar, 0.3);
                for (&g, &s) in got.iter().zip(&scalar) {
                    assert!((g - s).abs() <= 2e-6 * s.abs() + 1e-30);
                }
            }
        }
    }
}
