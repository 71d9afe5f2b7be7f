use candle_core::{CpuStorage, DType, Module, Result, Storage, Tensor};
use candle_nn::VarBuilder;
use half::bf16;
use std::sync::Arc;

use vla_kernels::matmul;
use vla_kernels::{Backend, Output};

/// From this many rows on, f32 layers — and bf16 layers on CPUs without AMX — run a packed GEMM
/// (`matmul::f32_packed_into` / `bf16_packed_into`: ours where AVX2 is the top level, else the
/// `gemm` crate) instead of our dot-product tiles.
const PACKED_MIN_ROWS: usize = 64;
/// bf16 layers on our AVX2 packed GEMM already from this many rows (the action expert's 50):
/// there, widening the weights once while packing beats widening them in every tile's
/// registers (the `prefix_gemm` bench: about even at 32 rows, ahead at 50).
const OUR_AVX2_BF16_MIN_ROWS: usize = 32;

/// Whether a layer of `rows` rows runs the packed kernels rather than the dot-product tiles.
fn packed_rows(bf16_weights: bool, rows: usize) -> bool {
    if !bf16_weights {
        rows >= PACKED_MIN_ROWS
    } else if matmul::packed::rows_on_our_avx2() {
        rows >= OUR_AVX2_BF16_MIN_ROWS
    } else {
        rows >= PACKED_MIN_ROWS && Backend::for_bf16_rows(rows) != Backend::Amx
    }
}

/// The kernel a linear layer of `rows` rows runs on this CPU, for reports (`vla bench` names
/// the action expert's).
pub fn linear_kernel_name(bf16_weights: bool, rows: usize) -> &'static str {
    if packed_rows(bf16_weights, rows) {
        matmul::many_rows_kernel_name(bf16_weights)
    } else if bf16_weights {
        vla_kernels::dispatch::kernel_name_for(Backend::for_bf16_rows(rows), true)
    } else {
        vla_kernels::dispatch::kernel_name(false)
    }
}

/// `y = x·Wᵀ + b` over the last dimension, for inputs of any rank.
///
/// The input is folded to two dimensions so that one GEMM covers every token of every batch
/// row. On the CPU, f32 and bf16 weights go through the kernels of
/// `vla_kernels::matmul`, reading the weight in its stored (out × in) layout with no copy or
/// conversion; bf16 weights multiply activations rounded to bf16 with f32 accumulation.
/// Other devices and dtypes use candle's matmul.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
    /// The bias in f32, added by the CPU kernels.
    bias_f32: Option<Vec<f32>>,
    /// bf16 weights repacked for AMX tiles, once, for layers run many times on few rows.
    amx: Option<Arc<matmul::AmxWeights>>,
}

impl Linear {
    pub fn new(weight: Tensor, bias: Option<Tensor>) -> Self {
        // A bias is small: keep an f32 copy for the kernels (`None` if it cannot be read).
        let bias_f32 = bias.as_ref().and_then(|b| {
            b.to_dtype(DType::F32)
                .and_then(|b| b.flatten_all()?.to_vec1::<f32>())
                .ok()
        });
        Self {
            weight,
            bias,
            bias_f32,
            amx: None,
        }
    }

    /// Repacks bf16 CPU weights into AMX tile order once, so that every later call skips the
    /// per-call repacking (worth it for the action expert: 50 rows, ten calls a chunk). Takes
    /// as much memory again as the weight; does nothing without AMX or for other weights.
    pub fn prepack_for_amx(&mut self) {
        if self.amx.is_some() || self.weight.dtype() != DType::BF16 {
            return;
        }
        let (n, k) = (self.weight.dims()[0], self.weight.dims()[1]);
        let (storage, layout) = self.weight.storage_and_layout();
        if let (Storage::Cpu(CpuStorage::BF16(w)), Some((start, end))) =
            (&*storage, layout.contiguous_offsets())
        {
            self.amx = matmul::AmxWeights::new(&w[start..end], n, k).map(Arc::new);
        }
    }

    pub fn load(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get((out_dim, in_dim), "weight")?;
        let bias = vb.get(out_dim, "bias")?;
        Ok(Self::new(weight, Some(bias)))
    }

    pub fn load_no_bias(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get((out_dim, in_dim), "weight")?;
        Ok(Self::new(weight, None))
    }

    pub fn out_dim(&self) -> usize {
        self.weight.dims()[0]
    }

    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The CPU kernels' result for (rows × in_dim) f32 activations, or `None` when this
    /// layer is not for them (another device, an unsupported dtype, a strided weight).
    fn forward_cpu(&self, x2: &Tensor, rows: usize, in_dim: usize) -> Result<Option<Tensor>> {
        if !x2.device().is_cpu()
            || x2.dtype() != DType::F32
            || (self.bias.is_some() && self.bias_f32.is_none())
        {
            return Ok(None);
        }
        let (w_storage, w_layout) = self.weight.storage_and_layout();
        let Some((w_start, w_end)) = w_layout.contiguous_offsets() else {
            return Ok(None);
        };
        let Storage::Cpu(w_cpu) = &*w_storage else {
            return Ok(None);
        };
        let x2 = x2.contiguous()?;
        let x_guard = x2.storage_and_layout();
        let Ok(x) = crate::host::f32_values(&x_guard, "activations") else {
            return Ok(None);
        };
        let n = self.out_dim();
        let bias = self.bias_f32.as_deref();
        // The kernels write every output before reading it: no zero-filling of the buffer.
        let mut y: Vec<f32> = Vec::with_capacity(rows * n);
        let out = Output::uninit(&mut y.spare_capacity_mut()[..rows * n]);
        match w_cpu {
            // Many rows (the prefix, the vision tower): the packed GEMM beats the dot products.
            CpuStorage::F32(w) if packed_rows(false, rows) => {
                matmul::f32_packed_into(x, &w[w_start..w_end], bias, out, rows, n, in_dim)
            }
            CpuStorage::F32(w) => {
                let backend = Backend::detect_f32();
                matmul::f32_into(backend, x, &w[w_start..w_end], bias, out, rows, n, in_dim)
            }
            // The same without AMX (the widened, or even vdpbf16ps, tiles are slower there).
            CpuStorage::BF16(w) if packed_rows(true, rows) => {
                matmul::bf16_packed_into(x, &w[w_start..w_end], bias, out, rows, n, in_dim)
            }
            CpuStorage::BF16(w) => {
                let w: &[bf16] = &w[w_start..w_end];
                let backend = Backend::for_bf16_rows(rows);
                let packed = self.amx.as_deref();
                matmul::bf16_into(backend, x, w, packed, bias, out, rows, n, in_dim)
            }
            _ => return Ok(None),
        }
        // SAFETY: the kernel above wrote all rows × n values.
        unsafe { y.set_len(rows * n) };
        Ok(Some(Tensor::from_vec(y, (rows, n), x2.device())?))
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims();
        let in_dim = dims[dims.len() - 1];
        let rows = x.elem_count() / in_dim;
        let mut out_dims = dims.to_vec();
        *out_dims.last_mut().expect("rank ≥ 1") = self.out_dim();
        let x2 = x.reshape((rows, in_dim))?;
        if let Some(y) = self.forward_cpu(&x2, rows, in_dim)? {
            return y.reshape(out_dims);
        }
        // Weights may be stored narrower (bf16) than the activations (f32): multiply in the
        // weights' dtype and hand back the activations' dtype.
        let x2 = x2.to_dtype(self.weight.dtype())?;
        let mut y = x2.matmul(&self.weight.t()?)?;
        if let Some(bias) = &self.bias {
            y = y.broadcast_add(bias)?;
        }
        y.to_dtype(x.dtype())?.reshape(out_dims)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use vla_kernels::test_values::values;

    /// Every row count a bf16 layer meets (the adaRMS 1, the action expert's 50, the prefix's
    /// hundreds) gives x rounded to bf16 times the bf16 weight, summed exactly (f64) but for
    /// f32 rounding, whichever kernel the rows route it to here.
    #[test]
    fn bf16_layers_compute_the_rounded_product_at_every_row_count() {
        let (n, k) = (40, 300);
        let w: Vec<bf16> = values(n * k, 7, 1.0)
            .into_iter()
            .map(bf16::from_f32)
            .collect();
        let bias = values(n, 8, 1.0);
        let weight = Tensor::from_vec(w.clone(), (n, k), &Device::Cpu).unwrap();
        let b = Tensor::from_vec(bias.clone(), n, &Device::Cpu).unwrap();
        let layer = Linear::new(weight, Some(b));
        for rows in [1, 15, 16, 31, 32, 50, 63, 64, 100] {
            let x = values(rows * k, rows as u64, 1.0);
            let input = Tensor::from_vec(x.clone(), (rows, k), &Device::Cpu).unwrap();
            let y: Vec<f32> = layer
                .forward(&input)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            for r in 0..rows {
                for c in 0..n {
                    let (mut want, mut size) = (bias[c] as f64, bias[c].abs() as f64);
                    for p in 0..k {
                        let xv = bf16::from_f32(x[r * k + p]).to_f64();
                        let prod = xv * w[c * k + p].to_f64();
                        want += prod;
                        size += prod.abs();
                    }
                    let got = y[r * n + c] as f64;
                    assert!(
                        (got - want).abs() <= 1e-5 * size,
                        "{rows} rows on {}: y[{r}][{c}] = {got}, want {want}",
                        linear_kernel_name(true, rows)
                    );
                }
            }
        }
    }

    /// bf16 on AVX2 runs the action expert's rows on our packed GEMM, fewer on the dot tiles.
    /// Where AVX2 is not this process's top level (this CPU has more and `VLA_CPU` does not
    /// cap it there), the test reruns itself alone at `VLA_CPU=avx2`; where the CPU lacks
    /// AVX2 + FMA (or `VLA_CPU` caps below it) it prints `NOT RUN` and asserts nothing.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn bf16_on_avx2_runs_the_expert_rows_packed() {
        use vla_kernels::cpu::CpuLevel;
        use vla_kernels::test_support::{not_run, run_test_at, why_not_here};
        const NAME: &str = "linear::tests::bf16_on_avx2_runs_the_expert_rows_packed";
        if let Some(why) = why_not_here(CpuLevel::Avx2) {
            not_run(CpuLevel::Avx2, &why, NAME);
            return;
        }
        if !matmul::packed::rows_on_our_avx2() {
            run_test_at(CpuLevel::Avx2, NAME);
            return;
        }
        let packed = "packed-avx2-fma-bf16-widened-in-packing";
        assert_eq!(linear_kernel_name(true, 50), packed);
        assert_eq!(linear_kernel_name(true, OUR_AVX2_BF16_MIN_ROWS), packed);
        assert_eq!(linear_kernel_name(true, 1), "avx2-fma-bf16-widened");
        assert_eq!(linear_kernel_name(false, 50), "avx2-fma");
        assert_eq!(linear_kernel_name(false, 64), "packed-avx2-fma");
    }
}
