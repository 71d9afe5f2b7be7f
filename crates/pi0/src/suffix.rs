//! π0's suffix: the state token and the action tokens after the prefix, and the velocity
//! field over them.
//!
//! lerobot builds the suffix `[state, action₀ … action_{p−1}]` with `att_masks = [1, 1, 0, …]`;
//! by `make_att_2d_masks` (a key is visible where its cumulative mask is ≤ the query's) the
//! state token attends to the valid prefix and itself, each action to the valid prefix, the
//! state and every action. So the state token never reads anything that changes between
//! denoising steps: its keys and values at each expert layer are computed once per
//! observation ([`Pi0::encode`]), and each step runs only the actions, attending to the
//! prefix cache, then the state block, then themselves. Positions continue the prefix's:
//! the state at `valid prefix length`, action i at `valid prefix length + 1 + i`.
//!
//! Capture reports the action queries over the logical keys `[image slots | token slots |
//! state | actions]`: the state key sits at logical index `images × patches + token slots`,
//! right after the last token slot (padding included) and before the first action.

use candle_core::{Module, Tensor};
use vla_backbone::{AttentionObserver, KvBlock};
use vla_core::{KeyLayout, PolicyError, Result, SampleOptions};
use vla_pi05::{sample_flow, time_embedding, ActionExpert, PiCore, PrefixCache, Sample};

use crate::inputs::Pi0Inputs;
use crate::model::Pi0;

/// One observation encoded: the prefix cache and the state token's keys and values per
/// expert layer, with the key layout the action queries read.
#[derive(Debug, Clone)]
pub struct Pi0Encoded {
    pub prefix: PrefixCache,
    /// One block of one token per expert layer.
    pub state_kv: Vec<KvBlock>,
    /// The prefix's layout with the state key after the token slots.
    pub layout: KeyLayout,
}

/// The prefix layout with the state token after it: one more logical key, kept, after the
/// last language token (so the intervention's language range is unchanged).
fn with_state_key(prefix: &KeyLayout) -> KeyLayout {
    let mut layout = prefix.clone();
    layout.kept.push(prefix.logical_prefix_len);
    layout.logical_prefix_len += 1;
    layout
}

impl Pi0 {
    /// The prefix pass, then the state token through the expert's layers (see the module doc).
    pub fn encode(&self, inputs: &Pi0Inputs) -> Result<Pi0Encoded> {
        let core = &self.core;
        let n = core.cfg.max_state_dim;
        if inputs.state.len() != n {
            return Err(PolicyError::Input(format!(
                "state has {} values, the model takes max_state_dim = {n} (pad with zeros)",
                inputs.state.len()
            )));
        }
        if let Some((i, v)) = inputs
            .state
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
        {
            return Err(PolicyError::Input(format!(
                "state value {i} is {v}, not a finite number"
            )));
        }
        let prefix = core.paligemma.encode_prefix(&inputs.prefix)?;
        let state = Tensor::from_vec(inputs.state.clone(), (1, 1, n), &core.device)?;
        let token = self.state_proj.forward(&state)?;
        let rope = core
            .expert_rope
            .table(&[prefix.len() as i64], &core.device)?;
        let state_kv = core
            .expert
            .encode_cache_after(&token, &rope, &[&prefix.kv])?;
        let layout = with_state_key(&prefix.layout);
        Ok(Pi0Encoded {
            prefix,
            state_kv,
            layout,
        })
    }

    /// Integrates the flow from `noise` (B, chunk, max_action_dim) to actions, reusing the
    /// encoding at every step; B > 1 draws several chunks from one encoding.
    pub fn sample(
        &self,
        encoded: &Pi0Encoded,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<Sample> {
        sample_flow(self, encoded, noise, options)
    }

    /// `sample_actions` of the reference: the encoding, then the Euler loop.
    pub fn sample_actions(
        &self,
        inputs: &Pi0Inputs,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<Sample> {
        self.sample(&self.encode(inputs)?, noise, options)
    }
}

impl ActionExpert for Pi0 {
    type Encoded = Pi0Encoded;

    fn core(&self) -> &PiCore {
        &self.core
    }

    fn key_layout(encoded: &Pi0Encoded) -> &KeyLayout {
        &encoded.layout
    }

    /// lerobot's `embed_suffix` for the actions and `denoise_step`: the time enters through
    /// the action-time MLP (no adaRMS, no conditioning of the norms).
    fn velocity(
        &self,
        encoded: &Pi0Encoded,
        x_t: &Tensor,
        t: f32,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        let core = &self.core;
        let (b, chunk, _) = x_t.dims3()?;
        let w = core.cfg.expert.width;
        let actions = self.action_in_proj.forward(x_t)?;
        let time = time_embedding(&core.cfg, t, &core.device)?
            .unsqueeze(0)?
            .broadcast_as((b, chunk, w))?
            .to_dtype(actions.dtype())?;
        let fused = Tensor::cat(&[&actions, &time], 2)?;
        let hidden = candle_nn::ops::silu(&self.action_time_mlp_in.forward(&fused)?)?;
        let tokens = self.action_time_mlp_out.forward(&hidden)?;
        let offset = encoded.prefix.len() as i64 + 1;
        let positions: Vec<i64> = (0..chunk as i64).map(|i| offset + i).collect();
        let rope = core.expert_rope.table(&positions, &core.device)?;
        let caches: [&[KvBlock]; 2] = [&encoded.prefix.kv, &encoded.state_kv];
        let hidden = core
            .expert
            .forward_after(&tokens, None, &rope, &caches, observer)?;
        Ok(self.action_out_proj.forward(&hidden)?)
    }
}
