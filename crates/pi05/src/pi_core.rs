//! The loaded parts every π model has — config, PaliGemma prefix, the Gemma action expert, its
//! rotary table — and the loader that opens a checkpoint around them.

use std::path::Path;
use std::sync::Arc;

use candle_core::Device;
use candle_nn::VarBuilder;
use vla_backbone::rope::Rope;
use vla_backbone::Decoder;
use vla_core::weights::NameScheme;
use vla_core::{PolicyError, Precision, Result};

use crate::checkpoint::Checkpoint;
use crate::config::{ModelConfig, PolicyType};
use crate::prefix::PaliGemma;

/// The parts of a π model every family has.
pub struct PiCore {
    pub cfg: ModelConfig,
    pub paligemma: PaliGemma,
    /// The Gemma action expert (`paligemma_with_expert.gemma_expert.model`).
    pub expert: Decoder,
    pub expert_rope: Rope,
    pub device: Device,
    pub precision: Precision,
}

impl PiCore {
    /// How many prefix passes this model has run since it was loaded.
    pub fn prefix_passes(&self) -> usize {
        self.paligemma.passes()
    }

    /// Opens the checkpoint in `dir` as `policy`'s type with tensors named by `names`, and
    /// builds the model `build` makes from the core and the policy-root `VarBuilder`; a missing
    /// or misshapen tensor is the loader's typed error naming file and tensor.
    pub fn load<T>(
        dir: &Path,
        policy: &PolicyType,
        names: &NameScheme,
        precision: Precision,
        device: &Device,
        build: impl FnOnce(PiCore, &VarBuilder) -> Result<T>,
    ) -> Result<T> {
        let checkpoint = Arc::new(Checkpoint::open_as(dir, policy, names)?);
        let (vb, errors) = checkpoint.var_builder(precision.weight_dtype(), device);
        let cfg = checkpoint.config().clone();
        PiCore::from_var_builder(cfg, &vb, precision, policy.adaptive_expert)
            .and_then(|core| build(core, &vb))
            .map_err(|e| match errors.take() {
                Some(checkpoint_error) => PolicyError::Checkpoint(checkpoint_error),
                None => e,
            })
    }

    /// `vb` is at the policy root (`paligemma_with_expert` below it); `adaptive`: the expert's
    /// norms are adaRMS conditioned on an expert-width vector (π0.5), else plain (π0).
    pub fn from_var_builder(
        cfg: ModelConfig,
        vb: &VarBuilder,
        precision: Precision,
        adaptive: bool,
    ) -> Result<Self> {
        let paligemma = PaliGemma::load(&cfg, vb)?;
        let expert_vb = vb
            .pp("paligemma_with_expert")
            .pp("gemma_expert")
            .pp("model");
        let e = &cfg.expert;
        let mut expert = Decoder::load(e, adaptive.then_some(e.width), expert_vb)?;
        // The expert runs its 50 rows ten times a chunk: its weights are repacked for AMX
        // once here instead of at every call (a no-op for f32 weights or without AMX).
        expert.prepack_for_amx();
        Ok(Self {
            expert_rope: Rope::new(e.head_dim, e.rope_theta),
            device: vb.device().clone(),
            paligemma,
            expert,
            precision,
            cfg,
        })
    }
}
