//! Eagle 2.5, GR00T N1.5's backbone: every camera through SigLIP (`post_layernorm` output), the
//! one-layer projector `mlp1` into the language model's width, those embeddings spliced into the
//! prompt's token embeddings at the `<IMG_CONTEXT>` positions (in order: camera after camera,
//! patch after patch), and the result through the kept Qwen3 layers and the final norm.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::VarBuilder;
use vla_backbone::linear::Linear;
use vla_backbone::VisionTower;

use crate::config::EagleConfig;
use crate::qwen3::Qwen3;

#[derive(Debug, Clone)]
pub struct Eagle {
    vision_model: VisionTower,
    mlp1: Linear,
    language_model: Qwen3,
    image_token: u32,
    tokens_per_image: usize,
}

impl Eagle {
    /// `vb` points at `backbone.eagle_model`; `llm_layers` is GR00T's `select_layer`.
    pub fn load(cfg: &EagleConfig, llm_layers: usize, vb: VarBuilder) -> Result<Self> {
        let vision = &cfg.vision_config;
        Ok(Self {
            vision_model: VisionTower::load(
                &vision.siglip(),
                vb.pp("vision_model").pp("vision_model"),
            )?,
            mlp1: Linear::load(
                vision.hidden_size,
                cfg.text_config.hidden_size,
                vb.pp("mlp1").pp(0),
            )?,
            language_model: Qwen3::load(&cfg.text_config, llm_layers, vb.pp("language_model"))?,
            image_token: cfg.image_token_index,
            tokens_per_image: vision.tokens_per_image(),
        })
    }

    pub fn image_token(&self) -> u32 {
        self.image_token
    }

    pub fn tokens_per_image(&self) -> usize {
        self.tokens_per_image
    }

    /// The cameras' embeddings in the language model's width, (cameras, tokens per image,
    /// hidden): SigLIP then `mlp1`.
    pub fn embed_images(&self, pixel_values: &Tensor) -> Result<Tensor> {
        self.mlp1.forward(&self.vision_model.forward(pixel_values)?)
    }

    /// The features (1, T, hidden) of one prompt `ids` (T) whose `<IMG_CONTEXT>` tokens stand for
    /// the `pixel_values` (cameras, 3, S, S) in [-1, 1].
    pub fn forward(&self, ids: &[u32], pixel_values: &Tensor) -> Result<Tensor> {
        let device = pixel_values.device();
        let cameras = pixel_values.dims()[0];
        let image_rows: Vec<usize> = (0..ids.len())
            .filter(|&i| ids[i] == self.image_token)
            .collect();
        if image_rows.len() != cameras * self.tokens_per_image {
            candle_core::bail!(
                "the prompt has {} image tokens, {cameras} camera(s) need {} ({} each)",
                image_rows.len(),
                cameras * self.tokens_per_image,
                self.tokens_per_image
            );
        }
        let ids_tensor = Tensor::new(ids, device)?.unsqueeze(0)?;
        let text = self.language_model.embed(&ids_tensor)?.squeeze(0)?;
        let hidden = text.dims()[1];
        let images = self
            .embed_images(pixel_values)?
            .reshape((cameras * self.tokens_per_image, hidden))?
            .to_dtype(DType::F32)?;
        // Row i of the result is text row i, or the next image row where ids[i] is the image token:
        // one gather over [text; images].
        let mut gather: Vec<u32> = (0..ids.len() as u32).collect();
        for (k, &row) in image_rows.iter().enumerate() {
            gather[row] = (ids.len() + k) as u32;
        }
        let table = Tensor::cat(&[&text, &images], 0)?;
        let embeds = table.index_select(&Tensor::new(gather.as_slice(), device)?, 0)?;
        self.language_model.forward(&embeds.unsqueeze(0)?)
    }
}
