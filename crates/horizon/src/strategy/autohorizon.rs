//! AutoHorizon (Alg. 1) behind the [`HorizonStrategy`] trait.

use crate::alg::{estimate_normalized, AutoHorizonConfig};
use crate::error::HorizonError;
use crate::strategy::interface::{ChunkRequest, Decision, HorizonStrategy, PredictedChunk};

/// AutoHorizon as a strategy: asks for the attention of
/// [`AutoHorizonConfig::capture_step`] and runs Alg. 1 on it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AutoHorizon {
    config: AutoHorizonConfig,
}

impl AutoHorizon {
    pub fn new(config: AutoHorizonConfig) -> Result<Self, HorizonError> {
        config.validate()?;
        Ok(Self { config })
    }

    pub fn config(&self) -> &AutoHorizonConfig {
        &self.config
    }
}

impl HorizonStrategy for AutoHorizon {
    fn request(&self) -> ChunkRequest {
        ChunkRequest {
            capture_step: Some(self.config.capture_step),
            samples: 1,
        }
    }

    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        chunk.validate()?;
        let attention = chunk
            .attention
            .as_ref()
            .ok_or(HorizonError::MissingAttention)?;
        let p = attention.prediction_horizon();
        if p != chunk.prediction_horizon {
            return Err(HorizonError::AttentionChunkMismatch {
                attention_p: p,
                chunk_p: chunk.prediction_horizon,
            });
        }
        let s = attention.normalized()?;
        let estimate = estimate_normalized(&s, p, &self.config);
        let mut decision = Decision::prefix_of(&chunk.actions, estimate.horizon, chunk.action_dim);
        decision.estimate = Some(estimate);
        Ok(decision)
    }
}
