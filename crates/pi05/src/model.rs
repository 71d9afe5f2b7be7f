//! The π0.5 network: the PaliGemma backbone (SigLIP → projector, Gemma 2B), the Gemma 300M
//! action expert with adaRMSNorm, and the action/time projections around it.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use candle_core::Device;
use candle_nn::{Embedding, VarBuilder};
use vla_backbone::linear::Linear;
use vla_backbone::rope::Rope;
use vla_backbone::{Decoder, VisionTower};

use crate::checkpoint::Checkpoint;
use crate::config::ModelConfig;
use vla_core::{PolicyError, Precision, Result};

/// The family's name, as users see it.
pub const FAMILY_NAME: &str = "π0.5";

pub struct Pi05 {
    pub(crate) cfg: ModelConfig,
    pub(crate) vision_tower: VisionTower,
    pub(crate) multi_modal_projector: Linear,
    pub(crate) embed_tokens: Embedding,
    pub(crate) language_model: Decoder,
    pub(crate) expert: Decoder,
    pub(crate) action_in_proj: Linear,
    pub(crate) action_out_proj: Linear,
    pub(crate) time_mlp_in: Linear,
    pub(crate) time_mlp_out: Linear,
    pub(crate) vlm_rope: Rope,
    pub(crate) expert_rope: Rope,
    pub(crate) device: Device,
    pub(crate) precision: Precision,
    /// Counts prefix (vision + language model) passes, so callers can verify that several
    /// noise samples shared one.
    pub(crate) prefix_passes: AtomicUsize,
}

impl Pi05 {
    /// Loads a checkpoint directory (lerobot or openpi PyTorch layout).
    pub fn load(dir: &Path, precision: Precision, device: &Device) -> Result<Self> {
        let checkpoint = Arc::new(Checkpoint::open(dir)?);
        let (vb, errors) = checkpoint.var_builder(precision.weight_dtype(), device);
        Self::from_var_builder(checkpoint.config().clone(), vb, precision).map_err(|e| match errors
            .take()
        {
            Some(checkpoint_error) => PolicyError::Checkpoint(checkpoint_error),
            None => e,
        })
    }

    /// `vb` is at the policy root (`paligemma_with_expert`, `action_in_proj`, … below it).
    pub fn from_var_builder(
        cfg: ModelConfig,
        vb: VarBuilder,
        precision: Precision,
    ) -> Result<Self> {
        let paligemma = vb.pp("paligemma_with_expert").pp("paligemma").pp("model");
        let expert_vb = vb
            .pp("paligemma_with_expert")
            .pp("gemma_expert")
            .pp("model");
        let (vlm, expert) = (&cfg.vlm, &cfg.expert);

        let vision_tower =
            VisionTower::load(&cfg.vision, paligemma.pp("vision_tower").pp("vision_model"))?;
        let multi_modal_projector = Linear::load(
            cfg.vision.hidden_size,
            vlm.width,
            paligemma.pp("multi_modal_projector").pp("linear"),
        )?;
        let lm = paligemma.pp("language_model");
        // PaliGemma ties its token embedding to lm_head, and `safetensors.torch.save_model`
        // keeps one name of a shared tensor: lerobot/pi05_base, lerobot <= 0.4.4 fine-tunes and
        // openpi's conversions hold it only as `…paligemma.lm_head.weight`. lerobot's loader
        // then copies lm_head into embed_tokens (`_fix_pytorch_state_dict_keys`); a file with
        // both keeps its embed_tokens (it is read after lm_head), and so do we.
        let lm_head = vb.pp("paligemma_with_expert").pp("paligemma").pp("lm_head");
        let embedding_vb = if !lm.pp("embed_tokens").contains_tensor("weight")
            && lm_head.contains_tensor("weight")
        {
            lm_head
        } else {
            lm.pp("embed_tokens")
        };
        let embeddings = embedding_vb.get((cfg.vocab_size, vlm.width), "weight")?;
        let embed_tokens = Embedding::new(embeddings, vlm.width);
        let language_model = Decoder::load(vlm, None, lm)?;
        let mut expert_decoder = Decoder::load(expert, Some(expert.width), expert_vb)?;
        // The expert runs its 50 rows ten times a chunk: its weights are repacked for AMX
        // once here instead of at every call (a no-op for f32 weights or without AMX).
        expert_decoder.prepack_for_amx();

        let w = expert.width;
        Ok(Self {
            action_in_proj: Linear::load(cfg.max_action_dim, w, vb.pp("action_in_proj"))?,
            action_out_proj: Linear::load(w, cfg.max_action_dim, vb.pp("action_out_proj"))?,
            time_mlp_in: Linear::load(w, w, vb.pp("time_mlp_in"))?,
            time_mlp_out: Linear::load(w, w, vb.pp("time_mlp_out"))?,
            vlm_rope: Rope::new(vlm.head_dim, vlm.rope_theta),
            expert_rope: Rope::new(expert.head_dim, expert.rope_theta),
            device: vb.device().clone(),
            vision_tower,
            multi_modal_projector,
            embed_tokens,
            language_model,
            expert: expert_decoder,
            precision,
            prefix_passes: AtomicUsize::new(0),
            cfg,
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// How many prefix passes this model has run since it was loaded.
    pub fn prefix_passes(&self) -> usize {
        self.prefix_passes.load(Ordering::Relaxed)
    }
}
