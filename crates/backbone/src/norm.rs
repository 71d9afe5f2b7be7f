use candle_core::{DType, Module, Result, Tensor, D};
use candle_nn::VarBuilder;

use crate::linear::Linear;

/// Gemma's RMSNorm: `x / rms(x) · (1 + w)`, computed in f32.
#[derive(Debug, Clone)]
pub struct RmsNorm {
    one_plus_weight: Tensor,
    eps: f64,
}

impl RmsNorm {
    pub fn load(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get(dim, "weight")?.to_dtype(DType::F32)?;
        Ok(Self {
            one_plus_weight: (weight + 1.0)?,
            eps,
        })
    }
}

impl Module for RmsNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        candle_nn::ops::rms_norm(x, &self.one_plus_weight, self.eps as f32)
    }
}

/// π0.5's adaptive RMSNorm: a dense layer maps the conditioning vector (the flow-matching
/// time embedding) to a per-channel scale, shift and residual gate.
#[derive(Debug, Clone)]
pub struct AdaRmsNorm {
    dense: Linear,
    ones: Tensor,
    eps: f64,
}

impl AdaRmsNorm {
    pub fn load(dim: usize, cond_dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        let dense = Linear::load(cond_dim, 3 * dim, vb.pp("dense"))?;
        let ones = Tensor::ones(dim, DType::F32, vb.device())?;
        Ok(Self { dense, ones, eps })
    }

    /// Returns `(norm(x)·(1+scale) + shift, gate)`; `x` is (B, T, W), `cond` is (B, W_cond).
    pub fn forward(&self, x: &Tensor, cond: &Tensor) -> Result<(Tensor, Tensor)> {
        let modulation = self.dense.forward(cond)?.unsqueeze(1)?;
        let chunks = modulation.chunk(3, D::Minus1)?;
        let (scale, shift, gate) = (&chunks[0], &chunks[1], &chunks[2]);
        let normed = candle_nn::ops::rms_norm(x, &self.ones, self.eps as f32)?;
        let out = normed
            .broadcast_mul(&(scale + 1.0)?)?
            .broadcast_add(shift)?;
        Ok((out, gate.clone()))
    }
}

/// The norm in front of a Gemma sub-block: plain in the PaliGemma decoder, adaptive in the
/// action expert, where it also yields the gate of the residual that follows.
#[derive(Debug, Clone)]
pub enum Norm {
    Plain(RmsNorm),
    Adaptive(AdaRmsNorm),
}

impl Norm {
    pub fn load(
        dim: usize,
        eps: f64,
        adaptive_cond_dim: Option<usize>,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(match adaptive_cond_dim {
            None => Norm::Plain(RmsNorm::load(dim, eps, vb)?),
            Some(cond_dim) => Norm::Adaptive(AdaRmsNorm::load(dim, cond_dim, eps, vb)?),
        })
    }

    /// Normalised input and the residual gate (`None` means an ungated residual `x + y`).
    pub fn forward(&self, x: &Tensor, cond: Option<&Tensor>) -> Result<(Tensor, Option<Tensor>)> {
        match (self, cond) {
            (Norm::Plain(norm), _) => Ok((norm.forward(x)?, None)),
            (Norm::Adaptive(norm), Some(cond)) => {
                let (out, gate) = norm.forward(x, cond)?;
                Ok((out, Some(gate)))
            }
            (Norm::Adaptive(_), None) => {
                candle_core::bail!("adaptive RMSNorm needs a conditioning vector")
            }
        }
    }
}

/// `x + y·gate`, or `x + y` without a gate.
pub fn gated_residual(x: &Tensor, y: &Tensor, gate: Option<&Tensor>) -> Result<Tensor> {
    match gate {
        None => x + y,
        Some(gate) => x + y.broadcast_mul(gate)?,
    }
}
