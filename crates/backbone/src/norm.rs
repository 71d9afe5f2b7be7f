use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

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
    modulations: Arc<Mutex<ModulationCache>>,
}

/// Modulations already computed, keyed by the conditioning vector's exact bits. The time
/// embedding takes the same few values (one per denoising step) on every chunk, while the
/// dense layer costs a pass over its 3·W × W weights for a single row — per layer and step.
/// Reusing the result is exact.
#[derive(Debug, Default)]
struct ModulationCache {
    entries: VecDeque<(Vec<usize>, Vec<u32>, Tensor)>,
}

/// Enough for a few step schedules in turn; the oldest entry goes first.
const CACHED_MODULATIONS: usize = 64;

impl ModulationCache {
    fn get_or_compute(
        &mut self,
        cond: &Tensor,
        compute: impl FnOnce() -> Result<Tensor>,
    ) -> Result<Tensor> {
        let dims = cond.dims().to_vec();
        let bits: Vec<u32> = cond
            .flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .map(|v| v.to_bits())
            .collect();
        if let Some((_, _, modulation)) = self
            .entries
            .iter()
            .find(|(d, b, _)| *d == dims && *b == bits)
        {
            return Ok(modulation.clone());
        }
        let modulation = compute()?;
        if self.entries.len() == CACHED_MODULATIONS {
            self.entries.pop_front();
        }
        self.entries.push_back((dims, bits, modulation.clone()));
        Ok(modulation)
    }
}

impl AdaRmsNorm {
    pub fn load(dim: usize, cond_dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        let dense = Linear::load(cond_dim, 3 * dim, vb.pp("dense"))?;
        let ones = Tensor::ones(dim, DType::F32, vb.device())?;
        Ok(Self {
            dense,
            ones,
            eps,
            modulations: Arc::default(),
        })
    }

    /// `dense(cond)`, from the cache when this exact f32 CPU `cond` was seen before.
    fn modulation(&self, cond: &Tensor) -> Result<Tensor> {
        if !cond.device().is_cpu() || cond.dtype() != DType::F32 {
            return self.dense.forward(cond);
        }
        // A poisoned lock only means another thread panicked mid-insert; the entries are whole.
        let mut cache = self
            .modulations
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        cache.get_or_compute(cond, || self.dense.forward(cond))
    }

    /// Returns `(norm(x)·(1+scale) + shift, gate)`; `x` is (B, T, W), `cond` is (B, W_cond).
    pub fn forward(&self, x: &Tensor, cond: &Tensor) -> Result<(Tensor, Tensor)> {
        let modulation = self.modulation(cond)?.unsqueeze(1)?;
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

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use candle_core::Device;
    use candle_nn::VarBuilder;

    use super::*;

    fn ada_norm() -> AdaRmsNorm {
        let dev = Device::Cpu;
        let (dim, cond_dim) = (4, 3);
        let w: Vec<f32> = (0..3 * dim * cond_dim)
            .map(|i| (i as f32 * 0.37).sin())
            .collect();
        let b: Vec<f32> = (0..3 * dim).map(|i| (i as f32 * 0.11).cos()).collect();
        let tensors = HashMap::from([
            (
                "dense.weight".to_string(),
                Tensor::from_vec(w, (3 * dim, cond_dim), &dev).unwrap(),
            ),
            (
                "dense.bias".to_string(),
                Tensor::from_vec(b, 3 * dim, &dev).unwrap(),
            ),
        ]);
        AdaRmsNorm::load(
            dim,
            cond_dim,
            1e-6,
            VarBuilder::from_tensors(tensors, DType::F32, &dev),
        )
        .unwrap()
    }

    fn run(norm: &AdaRmsNorm, cond: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let dev = Device::Cpu;
        let x = Tensor::from_vec(
            (0..8).map(|i| i as f32 - 3.5).collect::<Vec<_>>(),
            (1, 2, 4),
            &dev,
        )
        .unwrap();
        let cond = Tensor::from_vec(cond.to_vec(), (1, 3), &dev).unwrap();
        let (out, gate) = norm.forward(&x, &cond).unwrap();
        (
            out.flatten_all().unwrap().to_vec1().unwrap(),
            gate.flatten_all().unwrap().to_vec1().unwrap(),
        )
    }

    #[test]
    fn cached_modulations_equal_fresh_ones_and_follow_the_condition() {
        let cached = ada_norm();
        let conds = [
            [0.1f32, -0.2, 0.3],
            [0.5, 0.5, -1.0],
            [0.1, -0.2, 0.300_000_1],
        ];
        // Interleaved, repeated: every answer must be what a norm with an empty cache gives.
        for round in 0..3 {
            for cond in &conds {
                let fresh = run(&ada_norm(), cond);
                assert_eq!(run(&cached, cond), fresh, "round {round}, cond {cond:?}");
            }
        }
        assert_ne!(run(&cached, &conds[0]), run(&cached, &conds[1]));
        assert_eq!(
            cached.modulations.lock().unwrap().entries.len(),
            conds.len()
        );
    }

    #[test]
    fn the_cache_stays_bounded() {
        let norm = ada_norm();
        for i in 0..CACHED_MODULATIONS + 10 {
            run(&norm, &[i as f32, 0.0, 1.0]);
        }
        assert_eq!(
            norm.modulations.lock().unwrap().entries.len(),
            CACHED_MODULATIONS
        );
        // The newest entries are the ones kept, and still correct.
        let last = [(CACHED_MODULATIONS + 9) as f32, 0.0, 1.0];
        assert_eq!(run(&norm, &last), run(&ada_norm(), &last));
    }
}
