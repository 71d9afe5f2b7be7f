//! The π0.5 network: the PaliGemma backbone (SigLIP → projector, Gemma 2B), the Gemma 300M
//! action expert with adaRMSNorm ([`PiCore`]), and the action/time projections around it.

use std::path::Path;

use candle_core::{Device, Module, Tensor};
use candle_nn::VarBuilder;
use vla_backbone::linear::Linear;

use crate::checkpoint::PI05_NAMES;
use crate::config::{ModelConfig, PI05_TYPE};
use crate::pi_core::PiCore;
use crate::prefix::{PrefixCache, PrefixInputs};
use crate::sampler::{sample_flow, time_embedding, ActionExpert, Sample};
use vla_backbone::AttentionObserver;
use vla_core::{KeyLayout, Precision, Result, SampleOptions};

/// The family's name, as users see it.
pub const FAMILY_NAME: &str = "π0.5";

pub struct Pi05 {
    pub(crate) core: PiCore,
    pub(crate) action_in_proj: Linear,
    pub(crate) action_out_proj: Linear,
    pub(crate) time_mlp_in: Linear,
    pub(crate) time_mlp_out: Linear,
}

impl Pi05 {
    /// Loads a checkpoint directory (lerobot or openpi PyTorch layout).
    pub fn load(dir: &Path, precision: Precision, device: &Device) -> Result<Self> {
        PiCore::load(dir, &PI05_TYPE, &PI05_NAMES, precision, device, Self::build)
    }

    /// `vb` is at the policy root (`paligemma_with_expert`, `action_in_proj`, … below it).
    pub fn from_var_builder(
        cfg: ModelConfig,
        vb: VarBuilder,
        precision: Precision,
    ) -> Result<Self> {
        let core = PiCore::from_var_builder(cfg, &vb, precision, PI05_TYPE.adaptive_expert)?;
        Self::build(core, &vb)
    }

    fn build(core: PiCore, vb: &VarBuilder) -> Result<Self> {
        let (cfg, w) = (&core.cfg, core.cfg.expert.width);
        Ok(Self {
            action_in_proj: Linear::load(cfg.max_action_dim, w, vb.pp("action_in_proj"))?,
            action_out_proj: Linear::load(w, cfg.max_action_dim, vb.pp("action_out_proj"))?,
            time_mlp_in: Linear::load(w, w, vb.pp("time_mlp_in"))?,
            time_mlp_out: Linear::load(w, w, vb.pp("time_mlp_out"))?,
            core,
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.core.cfg
    }

    pub fn device(&self) -> &Device {
        &self.core.device
    }

    pub fn precision(&self) -> Precision {
        self.core.precision
    }

    /// How many prefix passes this model has run since it was loaded.
    pub fn prefix_passes(&self) -> usize {
        self.core.paligemma.passes()
    }

    /// Embeds the observation and runs the language model over it once.
    pub fn encode_prefix(&self, inputs: &PrefixInputs) -> Result<PrefixCache> {
        self.core.paligemma.encode_prefix(inputs)
    }

    /// The vision tower and projector over the kept cameras alone, for timing.
    pub fn embed_images(&self, inputs: &PrefixInputs) -> Result<Option<Tensor>> {
        self.core.paligemma.embed_images(inputs)
    }
}

impl ActionExpert for Pi05 {
    type Encoded = PrefixCache;

    fn core(&self) -> &PiCore {
        &self.core
    }

    fn key_layout(prefix: &PrefixCache) -> &KeyLayout {
        &prefix.layout
    }

    /// The time MLP silu(out(silu(in(emb)))) conditions every adaRMSNorm; the actions attend
    /// to the prefix and to each other.
    fn velocity(
        &self,
        prefix: &PrefixCache,
        x_t: &Tensor,
        t: f32,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        let core = &self.core;
        let chunk = x_t.dims()[1];
        let embedding = time_embedding(&core.cfg, t, &core.device)?;
        let hidden = candle_nn::ops::silu(&self.time_mlp_in.forward(&embedding)?)?;
        let cond = candle_nn::ops::silu(&self.time_mlp_out.forward(&hidden)?)?;
        let tokens = self.action_in_proj.forward(x_t)?;
        let offset = prefix.len() as i64;
        let positions: Vec<i64> = (0..chunk as i64).map(|i| offset + i).collect();
        let rope = core.expert_rope.table(&positions, &core.device)?;
        let hidden =
            core.expert
                .forward_with_cache(&tokens, Some(&cond), &rope, &prefix.kv, observer)?;
        Ok(self.action_out_proj.forward(&hidden)?)
    }
}

impl Pi05 {
    /// Integrates the flow from `noise` (B, chunk, max_action_dim) to actions, reusing the
    /// prefix cache at every step; B > 1 draws several chunks from one prefix pass.
    pub fn sample(
        &self,
        prefix: &PrefixCache,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<Sample> {
        sample_flow(self, prefix, noise, options)
    }

    /// `sample_actions` of the reference: prefix pass, then the Euler loop.
    pub fn sample_actions(
        &self,
        inputs: &PrefixInputs,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<Sample> {
        let prefix = self.encode_prefix(inputs)?;
        self.sample(&prefix, noise, options)
    }
}
