//! The π0.5 network: the PaliGemma backbone (SigLIP → projector, Gemma 2B), the Gemma 300M
//! action expert with adaRMSNorm, and the action/time projections around it.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use candle_core::{DType, Device};
use candle_nn::{Embedding, VarBuilder};
use vla_backbone::linear::Linear;
use vla_backbone::rope::Rope;
use vla_backbone::{cpu_level, CpuLevel, Decoder, VisionTower};

use crate::checkpoint::Checkpoint;
use crate::config::ModelConfig;
use crate::error::{PolicyError, Result};

/// How weights are held and multiplied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// Every weight converted to f32: the parity mode, matching lerobot in float32.
    F32,
    /// Weights kept in bf16, activations in f32 between layers.
    Bf16,
}

impl Precision {
    pub fn weight_dtype(self) -> DType {
        match self {
            Precision::F32 => DType::F32,
            Precision::Bf16 => DType::BF16,
        }
    }
}

impl Precision {
    /// The faster of the two on a CPU whose kernels run at `level` (see
    /// [`Precision::keeps_up_with_f32`]): bf16 wherever a bf16 kernel is at least as fast as
    /// f32, otherwise f32. This is `--precision auto`; it is about speed and memory (bf16 holds
    /// half the bytes), not parity, which needs f32.
    pub fn for_cpu(level: CpuLevel) -> Self {
        if Precision::Bf16.keeps_up_with_f32(level) {
            Precision::Bf16
        } else {
            Precision::F32
        }
    }

    /// Whether this precision's kernels are at least as fast as f32's at `level`. bf16 is,
    /// measured, on AMX tiles, AVX512-BF16 and the AVX-512F FMAs on widened bf16 values
    /// (docs/speed-notes.md), and on AVX2 since its many-row products widen bf16 while packing
    /// (a whole full-size π0.5 chunk on a Zen 3, README "Speed"; widening in a separate pass
    /// had made it 3–4 % slower than f32). Not on the scalar kernel, which converts every
    /// value in its inner loop; and NEON, never run, stays with f32.
    pub fn keeps_up_with_f32(self, level: CpuLevel) -> bool {
        match self {
            Precision::F32 => true,
            Precision::Bf16 => matches!(
                level,
                CpuLevel::Avx2 | CpuLevel::Avx512 | CpuLevel::Avx512Bf16 | CpuLevel::Amx
            ),
        }
    }

    /// A one-line warning when this precision is known to run slower than f32 at `level`
    /// (bf16 on the scalar kernel), for the command line to print once.
    pub fn slowdown_warning(self, level: CpuLevel) -> Option<String> {
        if self != Precision::Bf16 {
            return None;
        }
        match level {
            CpuLevel::Scalar => Some(
                "bf16 runs the scalar kernel here (no vector kernel on this CPU, or VLA_CPU caps \
                 them), slower than f32: --precision f32 or auto is faster"
                    .to_string(),
            ),
            _ => None,
        }
    }
}

/// `f32` / `float32`, `bf16` / `bfloat16`, or `auto`: [`Precision::for_cpu`] of this machine's
/// kernel level (`VLA_CPU` cap included), decided when parsed.
impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "f32" | "float32" => Ok(Precision::F32),
            "bf16" | "bfloat16" => Ok(Precision::Bf16),
            "auto" => Ok(Precision::for_cpu(cpu_level())),
            _ => Err(format!("unknown precision `{s}` (use f32, bf16 or auto)")),
        }
    }
}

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
