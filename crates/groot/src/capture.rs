//! Attention capture in GR00T's DiT: every block's post-softmax weights at the chosen
//! denoising steps, every head, over all the DiT tokens `[state (1) | future (32) | actions (16)]`
//! as queries.
//!
//! The odd blocks self-attend over those 49 tokens: AutoHorizon reads their action rows and
//! action columns (the last `horizon` tokens), the paper's "normalised action self-attention"
//! of GR00T N1.5 (supplement, "Attention Mechanism within GR00T N1.5"): the state and future
//! tokens are keys the actions attend to but not part of S — the horizon crate averages the
//! action × action block over blocks and heads and renormalises each row, so their share of a
//! row's weight only rescales it. The even blocks cross-attend to the vision-language features
//! (the paper's figure of GR00T's cross-attention); they are recorded too.

use std::time::{Duration, Instant};

use candle_core::{DType, Tensor};
use vla_backbone::AttentionObserver;
use vla_core::{AttentionCapture, KeyLayout};

/// Captured weights of batch row 0.
#[derive(Debug, Clone, PartialEq)]
pub struct GrootCapture {
    pub steps: Vec<usize>,
    pub heads: usize,
    /// DiT tokens: 1 state + future tokens + horizon actions.
    pub tokens: usize,
    pub horizon: usize,
    /// Block indices of the self-attention (odd) and cross-attention (even) blocks.
    pub self_blocks: Vec<usize>,
    pub cross_blocks: Vec<usize>,
    /// Vision-language tokens (the cross-attention's keys).
    pub vl_tokens: usize,
    /// (steps, self blocks, heads, tokens, tokens), row-major.
    pub self_attention: Vec<f32>,
    /// (steps, cross blocks, heads, tokens, vl tokens), row-major.
    pub cross_attention: Vec<f32>,
}

impl GrootCapture {
    /// The self-attention of the action queries, as the horizon code takes a capture:
    /// layers = the self-attention blocks, queries = the actions, keys = all DiT tokens (the
    /// 1 + future tokens first, in the layout's prefix slots, then the actions), and the
    /// action × action block beside it.
    pub fn action_self_attention(&self) -> AttentionCapture {
        let (t, p) = (self.tokens, self.horizon);
        let first_action = t - p;
        let mut weights = Vec::with_capacity(self.self_attention.len() / t * p);
        let mut action_weights = Vec::with_capacity(weights.capacity() / t * p);
        for block in self.self_attention.chunks_exact(t * t) {
            for row in block.chunks_exact(t).skip(first_action) {
                weights.extend_from_slice(row);
                action_weights.extend_from_slice(&row[first_action..]);
            }
        }
        AttentionCapture {
            steps: self.steps.clone(),
            layers: self.self_blocks.len(),
            heads: self.heads,
            queries: p,
            keys: t,
            weights,
            action_weights,
            // Drawn as two blocks before the actions: the state token, then the future tokens.
            layout: KeyLayout {
                logical_prefix_len: first_action,
                kept: (0..first_action).collect(),
                language: 0..0,
                camera_slots: vec![0..1, 1..first_action],
                token_slots: first_action..first_action,
            },
        }
    }
}

/// Records one step's blocks (batch row 0), self and cross apart, in block order.
pub(crate) struct StepRecorder {
    pub self_blocks: Vec<Tensor>,
    pub cross_blocks: Vec<Tensor>,
    pub is_self: Vec<bool>,
    /// Time spent taking the weights (all the work capture adds: the DiT computes them anyway).
    pub record_time: Duration,
}

impl AttentionObserver for StepRecorder {
    fn observe(&mut self, block: usize, probs: Tensor) -> candle_core::Result<Tensor> {
        let started = Instant::now();
        let row0 = probs.get(0)?.to_dtype(DType::F32)?;
        if self.is_self.get(block).copied().unwrap_or(false) {
            self.self_blocks.push(row0);
        } else {
            self.cross_blocks.push(row0);
        }
        self.record_time += started.elapsed();
        Ok(probs)
    }
}
