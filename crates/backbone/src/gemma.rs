//! The Gemma decoder, in the two roles π0 and π0.5 give it: the PaliGemma language model that
//! encodes the prefix into a key/value cache, and the action expert whose layers (adaptive in
//! π0.5, plain in π0) attend to that cache and to the action tokens.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::activation::gelu_tanh_mul;
use crate::attention::{attend, AttentionObserver, KvBlock};
use crate::linear::Linear;
use crate::norm::{gated_residual, Norm};
use crate::rope::RopeTable;

/// The decoder's sizes; as JSON (a checkpoint's `"architecture"` entries) the two constants
/// Gemma always uses may be left out.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GemmaConfig {
    pub width: usize,
    pub depth: usize,
    pub mlp_dim: usize,
    pub num_heads: usize,
    pub num_kv_heads: usize,
    pub head_dim: usize,
    #[serde(default = "GemmaConfig::default_rms_norm_eps")]
    pub rms_norm_eps: f64,
    #[serde(default = "GemmaConfig::default_rope_theta")]
    pub rope_theta: f32,
}

impl GemmaConfig {
    fn default_rms_norm_eps() -> f64 {
        1e-6
    }

    fn default_rope_theta() -> f32 {
        10_000.0
    }

    fn new(width: usize, mlp_dim: usize) -> Self {
        Self {
            width,
            depth: 18,
            mlp_dim,
            num_heads: 8,
            num_kv_heads: 1,
            head_dim: 256,
            rms_norm_eps: Self::default_rms_norm_eps(),
            rope_theta: Self::default_rope_theta(),
        }
    }

    pub fn gemma_2b() -> Self {
        Self::new(2048, 16_384)
    }

    pub fn gemma_300m() -> Self {
        Self::new(1024, 4096)
    }
}

/// The activation of a gated feed-forward's gate branch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateActivation {
    /// GeGLU (Gemma): `gelu_tanh(gate)`.
    GeluTanh,
    /// SwiGLU (Qwen, Llama): `silu(gate)`.
    Silu,
}

/// Gated feed-forward without biases: `down(act(gate(x)) · up(x))` (`…mlp.gate_proj`,
/// `up_proj`, `down_proj`).
#[derive(Debug, Clone)]
pub struct GatedMlp {
    gate_proj: Linear,
    up_proj: Linear,
    down_proj: Linear,
    activation: GateActivation,
}

impl GatedMlp {
    pub fn load(
        width: usize,
        mlp_dim: usize,
        activation: GateActivation,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            gate_proj: Linear::load_no_bias(width, mlp_dim, vb.pp("gate_proj"))?,
            up_proj: Linear::load_no_bias(width, mlp_dim, vb.pp("up_proj"))?,
            down_proj: Linear::load_no_bias(mlp_dim, width, vb.pp("down_proj"))?,
            activation,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (gate, up) = (self.gate_proj.forward(x)?, self.up_proj.forward(x)?);
        let hidden = match self.activation {
            GateActivation::GeluTanh => gelu_tanh_mul(&gate, &up)?,
            GateActivation::Silu => (candle_nn::ops::silu(&gate)? * up)?,
        };
        self.down_proj.forward(&hidden)
    }

    fn prepack_for_amx(&mut self) {
        for linear in [&mut self.gate_proj, &mut self.up_proj, &mut self.down_proj] {
            linear.prepack_for_amx();
        }
    }
}

#[derive(Debug, Clone)]
struct SelfAttention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    o_proj: Linear,
    num_heads: usize,
    num_kv_heads: usize,
    head_dim: usize,
}

impl SelfAttention {
    fn load(cfg: &GemmaConfig, vb: VarBuilder) -> Result<Self> {
        let (w, hd) = (cfg.width, cfg.head_dim);
        Ok(Self {
            q_proj: Linear::load_no_bias(w, cfg.num_heads * hd, vb.pp("q_proj"))?,
            k_proj: Linear::load_no_bias(w, cfg.num_kv_heads * hd, vb.pp("k_proj"))?,
            v_proj: Linear::load_no_bias(w, cfg.num_kv_heads * hd, vb.pp("v_proj"))?,
            o_proj: Linear::load_no_bias(cfg.num_heads * hd, w, vb.pp("o_proj"))?,
            num_heads: cfg.num_heads,
            num_kv_heads: cfg.num_kv_heads,
            head_dim: hd,
        })
    }

    /// Attends `x` to the `context` blocks (keys from elsewhere, e.g. the prefix cache), in
    /// order, followed by its own tokens; returns the output and the layer's own keys/values.
    fn forward(
        &self,
        x: &Tensor,
        rope: &RopeTable,
        context: &[&KvBlock],
        edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
    ) -> Result<(Tensor, KvBlock)> {
        let (b, t, _) = x.dims3()?;
        let split = |y: Tensor, heads: usize| {
            y.reshape((b, t, heads, self.head_dim))?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = rope.apply(&split(self.q_proj.forward(x)?, self.num_heads)?)?;
        let own = KvBlock {
            k: rope.apply(&split(self.k_proj.forward(x)?, self.num_kv_heads)?)?,
            v: split(self.v_proj.forward(x)?, self.num_kv_heads)?,
        };
        let scale = (self.head_dim as f64).powf(-0.5);
        let mut blocks = context.to_vec();
        blocks.push(&own);
        let out = attend(&q, &blocks, scale, edit_probs)?;
        Ok((self.o_proj.forward(&out)?, own))
    }
}

#[derive(Debug, Clone)]
pub struct DecoderLayer {
    input_layernorm: Norm,
    self_attn: SelfAttention,
    post_attention_layernorm: Norm,
    mlp: GatedMlp,
}

impl DecoderLayer {
    /// `adaptive_cond_dim`: `Some(width)` for the action expert's adaRMSNorm layers.
    pub fn load(
        cfg: &GemmaConfig,
        adaptive_cond_dim: Option<usize>,
        vb: VarBuilder,
    ) -> Result<Self> {
        let norm =
            |name: &str| Norm::load(cfg.width, cfg.rms_norm_eps, adaptive_cond_dim, vb.pp(name));
        Ok(Self {
            input_layernorm: norm("input_layernorm")?,
            self_attn: SelfAttention::load(cfg, vb.pp("self_attn"))?,
            post_attention_layernorm: norm("post_attention_layernorm")?,
            mlp: GatedMlp::load(
                cfg.width,
                cfg.mlp_dim,
                GateActivation::GeluTanh,
                vb.pp("mlp"),
            )?,
        })
    }

    pub fn forward(
        &self,
        x: &Tensor,
        cond: Option<&Tensor>,
        rope: &RopeTable,
        context: &[&KvBlock],
        edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
    ) -> Result<(Tensor, KvBlock)> {
        let (h, gate) = self.input_layernorm.forward(x, cond)?;
        let (attn, own_kv) = self.self_attn.forward(&h, rope, context, edit_probs)?;
        let x = gated_residual(x, &attn, gate.as_ref())?;
        let (h, gate) = self.post_attention_layernorm.forward(&x, cond)?;
        let x = gated_residual(&x, &self.mlp.forward(&h)?, gate.as_ref())?;
        Ok((x, own_kv))
    }
}

/// A stack of decoder layers and the final norm (`…model.layers.N`, `…model.norm`).
#[derive(Debug, Clone)]
pub struct Decoder {
    layers: Vec<DecoderLayer>,
    norm: Norm,
    cfg: GemmaConfig,
}

impl Decoder {
    pub fn load(
        cfg: &GemmaConfig,
        adaptive_cond_dim: Option<usize>,
        vb: VarBuilder,
    ) -> Result<Self> {
        let layers = (0..cfg.depth)
            .map(|i| DecoderLayer::load(cfg, adaptive_cond_dim, vb.pp("layers").pp(i)))
            .collect::<Result<Vec<_>>>()?;
        let norm = Norm::load(
            cfg.width,
            cfg.rms_norm_eps,
            adaptive_cond_dim,
            vb.pp("norm"),
        )?;
        Ok(Self {
            layers,
            norm,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &GemmaConfig {
        &self.cfg
    }

    /// Repacks every projection's bf16 weights for AMX tiles once (see
    /// [`Linear::prepack_for_amx`]): for the action expert, whose few rows run ten times a
    /// chunk.
    pub fn prepack_for_amx(&mut self) {
        for layer in &mut self.layers {
            let attn = &mut layer.self_attn;
            for linear in [
                &mut attn.q_proj,
                &mut attn.k_proj,
                &mut attn.v_proj,
                &mut attn.o_proj,
            ] {
                linear.prepack_for_amx();
            }
            layer.mlp.prepack_for_amx();
        }
    }

    /// Encodes a sequence that attends only to itself, returning every layer's keys/values
    /// (the prefix cache). The final hidden states are not needed by π0.5 and not computed.
    pub fn encode_cache(&self, x: &Tensor, rope: &RopeTable) -> Result<Vec<KvBlock>> {
        self.encode_cache_after(x, rope, &[])
    }

    /// [`Decoder::encode_cache`] for tokens that also attend to earlier caches (each one
    /// block per layer, read in order before the tokens' own keys): π0's state token, which
    /// reads the prefix cache but not the actions after it.
    pub fn encode_cache_after(
        &self,
        x: &Tensor,
        rope: &RopeTable,
        caches: &[&[KvBlock]],
    ) -> Result<Vec<KvBlock>> {
        self.check_caches(caches)?;
        let mut x = x.clone();
        let mut cache = Vec::with_capacity(self.layers.len());
        for (i, layer) in self.layers.iter().enumerate() {
            let is_last = i + 1 == self.layers.len();
            let (next, kv) = if is_last {
                // The last layer's output is unused: only its keys/values matter.
                let (h, _) = layer.input_layernorm.forward(&x, None)?;
                let (b, t, _) = h.dims3()?;
                let attn = &layer.self_attn;
                let split = |y: Tensor| {
                    y.reshape((b, t, attn.num_kv_heads, attn.head_dim))?
                        .transpose(1, 2)?
                        .contiguous()
                };
                let kv = KvBlock {
                    k: rope.apply(&split(attn.k_proj.forward(&h)?)?)?,
                    v: split(attn.v_proj.forward(&h)?)?,
                };
                (x.clone(), kv)
            } else {
                let context: Vec<&KvBlock> = caches.iter().map(|c| &c[i]).collect();
                layer.forward(&x, None, rope, &context, Ok)?
            };
            x = next;
            cache.push(kv);
        }
        Ok(cache)
    }

    fn check_caches(&self, caches: &[&[KvBlock]]) -> Result<()> {
        if let Some(cache) = caches.iter().find(|c| c.len() != self.layers.len()) {
            candle_core::bail!(
                "key/value cache has {} layers, decoder has {}",
                cache.len(),
                self.layers.len()
            );
        }
        Ok(())
    }

    /// Runs tokens that attend to `cache[layer]` and to each other, conditioned on `cond`,
    /// through every layer and the final norm.
    pub fn forward_with_cache(
        &self,
        x: &Tensor,
        cond: Option<&Tensor>,
        rope: &RopeTable,
        cache: &[KvBlock],
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        self.forward_after(x, cond, rope, &[cache], observer)
    }

    /// [`Decoder::forward_with_cache`] over several caches, read in order at each layer
    /// before the tokens' own keys (π0's actions: the prefix, then the state token).
    pub fn forward_after(
        &self,
        x: &Tensor,
        cond: Option<&Tensor>,
        rope: &RopeTable,
        caches: &[&[KvBlock]],
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        self.check_caches(caches)?;
        let mut x = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let context: Vec<&KvBlock> = caches.iter().map(|c| &c[i]).collect();
            let (next, _) = layer.forward(&x, cond, rope, &context, |p| observer.observe(i, p))?;
            x = next;
        }
        Ok(self.norm.forward(&x, cond)?.0)
    }
}
