//! The prefix: camera images and prompt tokens, embedded and encoded once per chunk into the
//! language model's key/value cache.
//!
//! Masked-off cameras and padding tokens are dropped before anything is computed. In the
//! reference they take part in the pass but receive exactly zero attention weight and do not
//! advance the position ids (`cumsum(valid) − 1`), so removing them changes no valid token's
//! result. [`KeyLayout`] remembers where the kept tokens sit in the reference's layout, so an
//! attention capture can still be reported over every slot.
//!
//! π0 has the same prefix (lerobot's `embed_prefix` is the same code in both), so
//! [`PaliGemma`] is public and `vla-pi0` holds one too.

use std::sync::atomic::{AtomicUsize, Ordering};

use candle_core::{Device, Module, Tensor};
use candle_nn::{Embedding, VarBuilder};
use vla_backbone::linear::Linear;
use vla_backbone::rope::Rope;
use vla_backbone::{Decoder, KvBlock, VisionTower};

use crate::config::ModelConfig;
use vla_core::{KeyLayout, PolicyError, Result};

/// The PaliGemma backbone that encodes the prefix: SigLIP and its projector, the token
/// embedding, the language model (`paligemma_with_expert.paligemma.model.…`).
pub struct PaliGemma {
    vision_tower: VisionTower,
    multi_modal_projector: Linear,
    embed_tokens: Embedding,
    language_model: Decoder,
    rope: Rope,
    image_size: usize,
    image_tokens: usize,
    vocab_size: usize,
    width: usize,
    device: Device,
    /// Counts prefix (vision + language model) passes, so callers can verify that several
    /// noise samples shared one.
    passes: AtomicUsize,
}

/// Raw model inputs, one observation: what lerobot's `sample_actions` takes.
#[derive(Debug, Clone)]
pub struct PrefixInputs {
    /// One (3, S, S) f32 image in [-1, 1] per camera slot; masked slots may hold anything.
    pub images: Vec<Tensor>,
    pub image_masks: Vec<bool>,
    /// `tokenizer_max_length` token slots.
    pub tokens: Vec<i64>,
    pub token_mask: Vec<bool>,
}

/// The encoded prefix: one key/value block per language-model layer.
#[derive(Debug, Clone)]
pub struct PrefixCache {
    pub kv: Vec<KvBlock>,
    pub layout: KeyLayout,
}

impl PrefixCache {
    pub fn len(&self) -> usize {
        self.layout.kept_len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl PaliGemma {
    /// `vb` is at the policy root (`paligemma_with_expert` below it).
    pub fn load(cfg: &ModelConfig, vb: &VarBuilder) -> Result<Self> {
        let paligemma = vb.pp("paligemma_with_expert").pp("paligemma");
        let model = paligemma.pp("model");
        let vlm = &cfg.vlm;
        let vision_tower =
            VisionTower::load(&cfg.vision, model.pp("vision_tower").pp("vision_model"))?;
        let multi_modal_projector = Linear::load(
            cfg.vision.hidden_size,
            vlm.width,
            model.pp("multi_modal_projector").pp("linear"),
        )?;
        let lm = model.pp("language_model");
        // PaliGemma ties its token embedding to lm_head, and `safetensors.torch.save_model`
        // keeps one name of a shared tensor: lerobot/pi05_base, lerobot <= 0.4.4 fine-tunes and
        // openpi's conversions hold it only as `…paligemma.lm_head.weight`. lerobot's loader
        // then copies lm_head into embed_tokens (`_fix_pytorch_state_dict_keys`); a file with
        // both keeps its embed_tokens (it is read after lm_head), and so do we.
        let lm_head = paligemma.pp("lm_head");
        let embedding_vb = if !lm.pp("embed_tokens").contains_tensor("weight")
            && lm_head.contains_tensor("weight")
        {
            lm_head
        } else {
            lm.pp("embed_tokens")
        };
        let embeddings = embedding_vb.get((cfg.vocab_size, vlm.width), "weight")?;
        Ok(Self {
            vision_tower,
            multi_modal_projector,
            embed_tokens: Embedding::new(embeddings, vlm.width),
            language_model: Decoder::load(vlm, None, lm)?,
            rope: Rope::new(vlm.head_dim, vlm.rope_theta),
            image_size: cfg.vision.image_size,
            image_tokens: cfg.image_tokens(),
            vocab_size: cfg.vocab_size,
            width: vlm.width,
            device: vb.device().clone(),
            passes: AtomicUsize::new(0),
        })
    }

    /// How many prefix passes this backbone has run since it was loaded.
    pub fn passes(&self) -> usize {
        self.passes.load(Ordering::Relaxed)
    }

    fn check_prefix_inputs(&self, inputs: &PrefixInputs) -> Result<()> {
        let bad = |msg: String| Err(PolicyError::Input(msg));
        let s = self.image_size;
        if inputs.images.len() != inputs.image_masks.len() {
            return bad(format!(
                "{} images but {} image masks",
                inputs.images.len(),
                inputs.image_masks.len()
            ));
        }
        for (i, image) in inputs.images.iter().enumerate() {
            if image.dims() != [3, s, s] {
                return bad(format!(
                    "image{i} has shape {:?}, expected [3, {s}, {s}]",
                    image.dims()
                ));
            }
        }
        if inputs.tokens.len() != inputs.token_mask.len() {
            return bad(format!(
                "{} tokens but {} token-mask entries",
                inputs.tokens.len(),
                inputs.token_mask.len()
            ));
        }
        let vocab = self.vocab_size as i64;
        for (i, (&token, &valid)) in inputs.tokens.iter().zip(&inputs.token_mask).enumerate() {
            if valid && !(0..vocab).contains(&token) {
                return bad(format!(
                    "token {i} is id {token}, outside the vocabulary [0, {vocab})"
                ));
            }
        }
        if !inputs.image_masks.iter().any(|&m| m) && !inputs.token_mask.iter().any(|&m| m) {
            return bad(
                "every camera and every token is masked off: nothing to condition on".into(),
            );
        }
        Ok(())
    }

    fn key_layout(&self, inputs: &PrefixInputs) -> KeyLayout {
        let per_image = self.image_tokens;
        let mut kept = Vec::new();
        let mut camera_slots = Vec::new();
        for (slot, &valid) in inputs.image_masks.iter().enumerate() {
            let slot_range = slot * per_image..(slot + 1) * per_image;
            if valid {
                kept.extend(slot_range.clone());
            }
            camera_slots.push(slot_range);
        }
        let image_len = inputs.image_masks.len() * per_image;
        let first_language = kept.len();
        kept.extend(
            inputs
                .token_mask
                .iter()
                .enumerate()
                .filter(|(_, &valid)| valid)
                .map(|(i, _)| image_len + i),
        );
        KeyLayout {
            logical_prefix_len: image_len + inputs.tokens.len(),
            language: first_language..kept.len(),
            kept,
            camera_slots,
            token_slots: image_len..image_len + inputs.tokens.len(),
        }
    }

    /// Vision tower and projector over the kept cameras, one batched pass: (n, patches, width).
    pub fn embed_images(&self, inputs: &PrefixInputs) -> Result<Option<Tensor>> {
        let kept: Vec<&Tensor> = inputs
            .images
            .iter()
            .zip(&inputs.image_masks)
            .filter(|(_, &valid)| valid)
            .map(|(image, _)| image)
            .collect();
        if kept.is_empty() {
            return Ok(None);
        }
        let batch = Tensor::stack(&kept, 0)?;
        let features = self.vision_tower.forward(&batch)?;
        Ok(Some(self.multi_modal_projector.forward(&features)?))
    }

    /// Token embeddings of the kept tokens, scaled by √width as Gemma does: (n, width).
    fn embed_language(&self, inputs: &PrefixInputs) -> Result<Option<Tensor>> {
        let ids: Vec<u32> = inputs
            .tokens
            .iter()
            .zip(&inputs.token_mask)
            .filter(|(_, &valid)| valid)
            .map(|(&id, _)| id as u32)
            .collect();
        if ids.is_empty() {
            return Ok(None);
        }
        let ids = Tensor::new(ids.as_slice(), &self.device)?;
        let embedded = self
            .embed_tokens
            .forward(&ids)?
            .to_dtype(candle_core::DType::F32)?;
        let scale = (self.width as f64).sqrt() as f32;
        Ok(Some((embedded * scale as f64)?))
    }

    /// Embeds the observation and runs the language model over it, keeping every layer's
    /// keys and values for the denoising steps.
    pub fn encode_prefix(&self, inputs: &PrefixInputs) -> Result<PrefixCache> {
        self.check_prefix_inputs(inputs)?;
        self.passes.fetch_add(1, Ordering::Relaxed);
        let layout = self.key_layout(inputs);

        let mut parts = Vec::new();
        if let Some(images) = self.embed_images(inputs)? {
            let (n, patches, width) = images.dims3()?;
            parts.push(images.reshape((n * patches, width))?);
        }
        if let Some(language) = self.embed_language(inputs)? {
            parts.push(language);
        }
        let prefix = Tensor::cat(&parts, 0)?.unsqueeze(0)?;

        let positions: Vec<i64> = (0..layout.kept_len() as i64).collect();
        let rope = self.rope.table(&positions, &self.device)?;
        let kv = self.language_model.encode_cache(&prefix, &rope)?;
        Ok(PrefixCache { kv, layout })
    }
}
