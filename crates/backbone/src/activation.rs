//! GELU (tanh approximation) on tensors: contiguous f32 CPU tensors go through the kernel of
//! `vla_kernels::activation` in place, everything else through candle's `gelu`.

use candle_core::{Result, Tensor};
use vla_kernels::activation::gelu_tanh_into;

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
    let guard = t.storage_and_layout();
    crate::host::f32_values(&guard, "activations").ok().map(f)
}

fn map(like: &Tensor, x: &[f32], up: Option<&[f32]>) -> Result<Tensor> {
    // Every element is written by the kernel, so the buffer is not zero-filled first.
    let mut out: Vec<f32> = Vec::with_capacity(x.len());
    gelu_tanh_into(x, up, &mut out.spare_capacity_mut()[..x.len()]);
    // SAFETY: gelu_tanh_into wrote all x.len() values.
    unsafe { out.set_len(x.len()) };
    Tensor::from_vec(out, like.shape(), like.device())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn contiguous_tensors_get_the_kernels_values() {
        let xs: Vec<f32> = (0..37).map(|i| i as f32 / 5.0 - 3.0).collect();
        let ups: Vec<f32> = (0..37).map(|i| 1.0 + i as f32).collect();
        let gate = Tensor::from_vec(xs.clone(), (1, 37), &Device::Cpu).unwrap();
        let up = Tensor::from_vec(ups.clone(), (1, 37), &Device::Cpu).unwrap();
        let geglu = gelu_tanh_mul(&gate, &up).unwrap().flatten_all().unwrap();
        let gelu = gelu_tanh(&gate).unwrap().flatten_all().unwrap();
        let kernel = vla_kernels::activation::gelu_tanh;
        assert_eq!(geglu.to_vec1::<f32>().unwrap(), kernel(&xs, Some(&ups)));
        assert_eq!(gelu.to_vec1::<f32>().unwrap(), kernel(&xs, None));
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
