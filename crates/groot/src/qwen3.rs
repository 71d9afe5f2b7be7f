//! Qwen3, the language model of Eagle 2.5: a causal decoder with grouped-query attention,
//! RMSNorm on every head's queries and keys before the rotary embedding, and a SwiGLU MLP
//! (the backbone's gated MLP with SiLU).
//! GR00T keeps only its first `select_layer` layers and reads their output after the final norm.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::{Embedding, RmsNorm, VarBuilder};
use vla_backbone::attention::{attend_causal, KvBlock};
use vla_backbone::linear::Linear;
use vla_backbone::rope::Rope;
use vla_backbone::{GateActivation, GatedMlp};

use crate::config::Qwen3Config;

/// Qwen3's RMSNorm, `x / rms(x) · w`, in f32 whatever the weights' storage dtype.
fn rms_norm(dim: usize, eps: f64, vb: VarBuilder) -> Result<RmsNorm> {
    let weight = vb.get(dim, "weight")?.to_dtype(DType::F32)?;
    Ok(RmsNorm::new(weight, eps))
}

fn projection(cfg: &Qwen3Config, input: usize, output: usize, vb: VarBuilder) -> Result<Linear> {
    if cfg.attention_bias {
        Linear::load(input, output, vb)
    } else {
        Linear::load_no_bias(input, output, vb)
    }
}

#[derive(Debug, Clone)]
struct Attention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    o_proj: Linear,
    q_norm: RmsNorm,
    k_norm: RmsNorm,
    heads: usize,
    kv_heads: usize,
    head_dim: usize,
}

impl Attention {
    fn load(cfg: &Qwen3Config, vb: VarBuilder) -> Result<Self> {
        let (h, d) = (cfg.hidden_size, cfg.head_dim);
        let (q, kv) = (cfg.num_attention_heads * d, cfg.num_key_value_heads * d);
        Ok(Self {
            q_proj: projection(cfg, h, q, vb.pp("q_proj"))?,
            k_proj: projection(cfg, h, kv, vb.pp("k_proj"))?,
            v_proj: projection(cfg, h, kv, vb.pp("v_proj"))?,
            o_proj: projection(cfg, q, h, vb.pp("o_proj"))?,
            q_norm: rms_norm(d, cfg.rms_norm_eps, vb.pp("q_norm"))?,
            k_norm: rms_norm(d, cfg.rms_norm_eps, vb.pp("k_norm"))?,
            heads: cfg.num_attention_heads,
            kv_heads: cfg.num_key_value_heads,
            head_dim: d,
        })
    }

    fn forward(&self, x: &Tensor, rope: &vla_backbone::rope::RopeTable) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        // (B, T, heads·D) → per-head norm → (B, heads, T, D) → rotary.
        let heads = |y: Tensor, n: usize, norm: &RmsNorm| -> Result<Tensor> {
            let y = norm.forward(&y.reshape((b, t, n, self.head_dim))?)?;
            rope.apply(&y.transpose(1, 2)?.contiguous()?)
        };
        let q = heads(self.q_proj.forward(x)?, self.heads, &self.q_norm)?;
        let k = heads(self.k_proj.forward(x)?, self.kv_heads, &self.k_norm)?;
        let v = self
            .v_proj
            .forward(x)?
            .reshape((b, t, self.kv_heads, self.head_dim))?
            .transpose(1, 2)?
            .contiguous()?;
        let out = attend_causal(&q, &KvBlock { k, v }, (self.head_dim as f64).powf(-0.5))?;
        self.o_proj.forward(&out)
    }
}

#[derive(Debug, Clone)]
struct DecoderLayer {
    input_layernorm: RmsNorm,
    self_attn: Attention,
    post_attention_layernorm: RmsNorm,
    mlp: GatedMlp,
}

impl DecoderLayer {
    fn load(cfg: &Qwen3Config, vb: VarBuilder) -> Result<Self> {
        let (h, eps) = (cfg.hidden_size, cfg.rms_norm_eps);
        Ok(Self {
            input_layernorm: rms_norm(h, eps, vb.pp("input_layernorm"))?,
            self_attn: Attention::load(cfg, vb.pp("self_attn"))?,
            post_attention_layernorm: rms_norm(h, eps, vb.pp("post_attention_layernorm"))?,
            mlp: GatedMlp::load(h, cfg.intermediate_size, GateActivation::Silu, vb.pp("mlp"))?,
        })
    }

    fn forward(&self, x: &Tensor, rope: &vla_backbone::rope::RopeTable) -> Result<Tensor> {
        let x = (x + self
            .self_attn
            .forward(&self.input_layernorm.forward(x)?, rope)?)?;
        &x + self
            .mlp
            .forward(&self.post_attention_layernorm.forward(&x)?)?
    }
}

/// The embedding and the first `layers` decoder layers of `…language_model.model`, and its norm.
#[derive(Debug, Clone)]
pub struct Qwen3 {
    embed_tokens: Embedding,
    layers: Vec<DecoderLayer>,
    norm: RmsNorm,
    rope: Rope,
}

impl Qwen3 {
    /// `vb` points at `…language_model` (`Qwen3ForCausalLM`); `layers` is how many are kept.
    pub fn load(cfg: &Qwen3Config, layers: usize, vb: VarBuilder) -> Result<Self> {
        let h = cfg.hidden_size;
        let lm_head = vb.pp("lm_head");
        let vb = vb.pp("model");
        // Qwen3-1.7B ties its embedding to lm_head, and `safetensors.torch.save_model` (lerobot's
        // save path) keeps one name of a shared tensor: the LeRobot layout holds it only as
        // `…language_model.lm_head.weight`, the Isaac layout only as `…embed_tokens.weight`.
        let embedding_vb = if !vb.pp("embed_tokens").contains_tensor("weight")
            && lm_head.contains_tensor("weight")
        {
            lm_head
        } else {
            vb.pp("embed_tokens")
        };
        let embeddings = embedding_vb
            .get((cfg.vocab_size, h), "weight")?
            .to_dtype(DType::F32)?;
        Ok(Self {
            embed_tokens: Embedding::new(embeddings, h),
            layers: (0..layers)
                .map(|i| DecoderLayer::load(cfg, vb.pp("layers").pp(i)))
                .collect::<Result<_>>()?,
            norm: rms_norm(h, cfg.rms_norm_eps, vb.pp("norm"))?,
            rope: Rope::new(cfg.head_dim, cfg.rope_theta() as f32),
        })
    }

    /// Token embeddings (B, T, hidden) of `ids` (B, T).
    pub fn embed(&self, ids: &Tensor) -> Result<Tensor> {
        self.embed_tokens.forward(ids)
    }

    /// Runs the kept layers over `embeds` (B, T, hidden) at positions 0..T and applies the
    /// final norm.
    pub fn forward(&self, embeds: &Tensor) -> Result<Tensor> {
        let t = embeds.dims()[1];
        let positions: Vec<i64> = (0..t as i64).collect();
        let rope = self.rope.table(&positions, embeds.device())?;
        let mut x = embeds.clone();
        for layer in &self.layers {
            x = layer.forward(&x, &rope)?;
        }
        self.norm.forward(&x)
    }
}
