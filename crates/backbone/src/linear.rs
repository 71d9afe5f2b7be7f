use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

/// `y = x·Wᵀ + b` over the last dimension, for inputs of any rank.
///
/// The input is folded to two dimensions so that one GEMM covers every token of every batch
/// row; candle's batched path would broadcast the weight instead.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    pub fn new(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self { weight, bias }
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
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims();
        let in_dim = dims[dims.len() - 1];
        let rows = x.elem_count() / in_dim;
        // Weights may be stored narrower (bf16) than the activations (f32): multiply in the
        // weights' dtype and hand back the activations' dtype.
        let x2 = x.reshape((rows, in_dim))?.to_dtype(self.weight.dtype())?;
        let mut y = x2.matmul(&self.weight.t()?)?;
        if let Some(bias) = &self.bias {
            y = y.broadcast_add(bias)?;
        }
        let y = y.to_dtype(x.dtype())?;
        let mut out_dims = dims.to_vec();
        *out_dims.last_mut().expect("rank ≥ 1") = self.out_dim();
        y.reshape(out_dims)
    }
}
