//! SigLIP vision tower (So400m/14 in π0.5): patch embedding, learned positions, pre-LN
//! encoder layers, post-layernorm, no pooling head.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::{LayerNorm, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::activation::gelu_tanh;
use crate::attention::{attend, KvBlock};
use crate::linear::Linear;

/// The vision tower's sizes, named as in HF's `SiglipVisionConfig`; as JSON the layer-norm
/// epsilon (SigLIP's 1e-6) may be left out.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SiglipConfig {
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub patch_size: usize,
    pub image_size: usize,
    #[serde(default = "SiglipConfig::default_layer_norm_eps")]
    pub layer_norm_eps: f64,
}

impl SiglipConfig {
    fn default_layer_norm_eps() -> f64 {
        1e-6
    }

    /// So400m/14 at 224 px, as PaliGemma uses it.
    pub fn so400m_patch14_224() -> Self {
        Self {
            hidden_size: 1152,
            intermediate_size: 4304,
            num_hidden_layers: 27,
            num_attention_heads: 16,
            patch_size: 14,
            image_size: 224,
            layer_norm_eps: Self::default_layer_norm_eps(),
        }
    }

    pub fn num_patches(&self) -> usize {
        (self.image_size / self.patch_size).pow(2)
    }
}

fn layer_norm(dim: usize, eps: f64, vb: VarBuilder) -> Result<LayerNorm> {
    // Normalisation runs on the f32 activations whatever the weights' storage dtype.
    let weight = vb.get(dim, "weight")?.to_dtype(DType::F32)?;
    let bias = vb.get(dim, "bias")?.to_dtype(DType::F32)?;
    Ok(LayerNorm::new(weight, bias, eps))
}

#[derive(Debug, Clone)]
struct EncoderLayer {
    layer_norm1: LayerNorm,
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    out_proj: Linear,
    layer_norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    heads: usize,
}

impl EncoderLayer {
    fn load(cfg: &SiglipConfig, vb: VarBuilder) -> Result<Self> {
        let h = cfg.hidden_size;
        let attn = vb.pp("self_attn");
        let mlp = vb.pp("mlp");
        Ok(Self {
            layer_norm1: layer_norm(h, cfg.layer_norm_eps, vb.pp("layer_norm1"))?,
            q_proj: Linear::load(h, h, attn.pp("q_proj"))?,
            k_proj: Linear::load(h, h, attn.pp("k_proj"))?,
            v_proj: Linear::load(h, h, attn.pp("v_proj"))?,
            out_proj: Linear::load(h, h, attn.pp("out_proj"))?,
            layer_norm2: layer_norm(h, cfg.layer_norm_eps, vb.pp("layer_norm2"))?,
            fc1: Linear::load(h, cfg.intermediate_size, mlp.pp("fc1"))?,
            fc2: Linear::load(cfg.intermediate_size, h, mlp.pp("fc2"))?,
            heads: cfg.num_attention_heads,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, h) = x.dims3()?;
        let head_dim = h / self.heads;
        let split = |y: Tensor| y.reshape((b, t, self.heads, head_dim))?.transpose(1, 2);

        let normed = self.layer_norm1.forward(x)?;
        let q = split(self.q_proj.forward(&normed)?)?;
        let own = KvBlock {
            k: split(self.k_proj.forward(&normed)?)?,
            v: split(self.v_proj.forward(&normed)?)?,
        };
        let attn = attend(&q, &[&own], (head_dim as f64).powf(-0.5), Ok)?;
        let x = (x + self.out_proj.forward(&attn)?)?;

        let normed = self.layer_norm2.forward(&x)?;
        let mlp = self.fc2.forward(&gelu_tanh(&self.fc1.forward(&normed)?)?)?;
        x + mlp
    }
}

#[derive(Debug, Clone)]
pub struct VisionTower {
    patch_embedding: Linear,
    position_embedding: Tensor,
    layers: Vec<EncoderLayer>,
    post_layernorm: LayerNorm,
    cfg: SiglipConfig,
}

impl VisionTower {
    /// `vb` points at `…vision_tower.vision_model`.
    pub fn load(cfg: &SiglipConfig, vb: VarBuilder) -> Result<Self> {
        let p = cfg.patch_size;
        let h = cfg.hidden_size;
        let emb = vb.pp("embeddings");
        // The patch convolution has stride = kernel, so it is a linear map of each
        // flattened (channel, row, column) patch.
        let conv_weight = emb.pp("patch_embedding").get((h, 3, p, p), "weight")?;
        let conv_bias = emb.pp("patch_embedding").get(h, "bias")?;
        let patch_embedding = Linear::new(conv_weight.reshape((h, 3 * p * p))?, Some(conv_bias));
        let position_embedding = emb
            .pp("position_embedding")
            .get((cfg.num_patches(), h), "weight")?;
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| EncoderLayer::load(cfg, vb.pp("encoder").pp("layers").pp(i)))
            .collect::<Result<Vec<_>>>()?;
        let post_layernorm = layer_norm(h, cfg.layer_norm_eps, vb.pp("post_layernorm"))?;
        Ok(Self {
            patch_embedding,
            position_embedding,
            layers,
            post_layernorm,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &SiglipConfig {
        &self.cfg
    }

    /// `images` (B, 3, S, S) in [-1, 1] → (B, patches, hidden).
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        let (b, c, height, width) = images.dims4()?;
        let p = self.cfg.patch_size;
        if c != 3 || height != self.cfg.image_size || width != self.cfg.image_size {
            candle_core::bail!(
                "vision tower expects images of shape (B, 3, {s}, {s}), got {:?}",
                images.dims(),
                s = self.cfg.image_size
            );
        }
        let (gh, gw) = (height / p, width / p);
        let patches = images
            .reshape((b, c, gh, p, gw, p))?
            .permute((0, 2, 4, 1, 3, 5))?
            .contiguous()?
            .reshape((b, gh * gw, c * p * p))?;
        let mut x = self
            .patch_embedding
            .forward(&patches)?
            .broadcast_add(&self.position_embedding.to_dtype(images.dtype())?)?;
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        self.post_layernorm.forward(&x)
    }
}
