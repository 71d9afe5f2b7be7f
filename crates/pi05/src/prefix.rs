//! The prefix: camera images and prompt tokens, embedded and encoded once per chunk into the
//! language model's key/value cache.
//!
//! Masked-off cameras and padding tokens are dropped before anything is computed. In the
//! reference they take part in the pass but receive exactly zero attention weight and do not
//! advance the position ids (`cumsum(valid) − 1`), so removing them changes no valid token's
//! result. [`KeyLayout`] remembers where the kept tokens sit in the reference's layout, so an
//! attention capture can still be reported over every slot.

use std::sync::atomic::Ordering;

use candle_core::{Module, Tensor};
use vla_backbone::KvBlock;

use crate::model::Pi05;
use vla_core::{KeyLayout, PolicyError, Result};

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

impl Pi05 {
    fn check_prefix_inputs(&self, inputs: &PrefixInputs) -> Result<()> {
        let bad = |msg: String| Err(PolicyError::Input(msg));
        let s = self.cfg.vision.image_size;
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
        let vocab = self.cfg.vocab_size as i64;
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
        let per_image = self.cfg.image_tokens();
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
        let scale = (self.cfg.vlm.width as f64).sqrt() as f32;
        Ok(Some((embedded * scale as f64)?))
    }

    /// Embeds the observation and runs the language model over it, keeping every layer's
    /// keys and values for the denoising steps.
    pub fn encode_prefix(&self, inputs: &PrefixInputs) -> Result<PrefixCache> {
        self.check_prefix_inputs(inputs)?;
        self.prefix_passes.fetch_add(1, Ordering::Relaxed);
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
        let rope = self.vlm_rope.table(&positions, &self.device)?;
        let kv = self.language_model.encode_cache(&prefix, &rope)?;
        Ok(PrefixCache { kv, layout })
    }
}
