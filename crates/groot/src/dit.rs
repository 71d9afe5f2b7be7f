//! The transformer blocks of GR00T's action head, as diffusers and lerobot's
//! `cross_attention_dit.py` build them: the DiT that denoises the action tokens (AdaLayerNorm
//! from the timestep embedding, even blocks cross-attending to the vision-language features,
//! odd blocks self-attending) and the plain pre-LN transformer over the VL features.

use candle_core::{DType, Module, Result, Tensor, D};
use candle_nn::{LayerNorm, VarBuilder};
use vla_backbone::activation::gelu_tanh;
use vla_backbone::attention::{attend, KvBlock};
use vla_backbone::linear::Linear;
use vla_backbone::AttentionObserver;

use crate::config::{DitConfig, TransformerConfig};

/// LayerNorm with learned weight and bias, in f32.
pub(crate) fn layer_norm(dim: usize, eps: f64, vb: VarBuilder) -> Result<LayerNorm> {
    let weight = vb.get(dim, "weight")?.to_dtype(DType::F32)?;
    let bias = vb.get(dim, "bias")?.to_dtype(DType::F32)?;
    Ok(LayerNorm::new(weight, bias, eps))
}

/// LayerNorm without parameters (`elementwise_affine=False`).
fn bare_layer_norm(dim: usize, eps: f64, vb: &VarBuilder) -> Result<LayerNorm> {
    let ones = Tensor::ones(dim, DType::F32, vb.device())?;
    let zeros = Tensor::zeros(dim, DType::F32, vb.device())?;
    Ok(LayerNorm::new(ones, zeros, eps))
}

fn linear(input: usize, output: usize, bias: bool, vb: VarBuilder) -> Result<Linear> {
    if bias {
        Linear::load(input, output, vb)
    } else {
        Linear::load_no_bias(input, output, vb)
    }
}

/// diffusers' `Attention` (`attn1`): separate q/k/v projections, keys and values from the
/// context when one is given, scale `head_dim^-½`, output projection `to_out.0`.
#[derive(Debug, Clone)]
struct Attention {
    to_q: Linear,
    to_k: Linear,
    to_v: Linear,
    to_out: Linear,
    heads: usize,
    head_dim: usize,
}

impl Attention {
    fn load(
        dim: usize,
        context_dim: usize,
        heads: usize,
        head_dim: usize,
        bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        let inner = heads * head_dim;
        Ok(Self {
            to_q: linear(dim, inner, bias, vb.pp("to_q"))?,
            to_k: linear(context_dim, inner, bias, vb.pp("to_k"))?,
            to_v: linear(context_dim, inner, bias, vb.pp("to_v"))?,
            to_out: Linear::load(inner, dim, vb.pp("to_out").pp(0))?,
            heads,
            head_dim,
        })
    }

    fn forward(
        &self,
        x: &Tensor,
        context: Option<&Tensor>,
        edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
    ) -> Result<Tensor> {
        let context = context.unwrap_or(x);
        let split = |y: Tensor| -> Result<Tensor> {
            let (b, t, _) = y.dims3()?;
            y.reshape((b, t, self.heads, self.head_dim))?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = split(self.to_q.forward(x)?)?;
        let kv = KvBlock {
            k: split(self.to_k.forward(context)?)?,
            v: split(self.to_v.forward(context)?)?,
        };
        let out = attend(&q, &[&kv], (self.head_dim as f64).powf(-0.5), edit_probs)?;
        self.to_out.forward(&out)
    }
}

/// diffusers' `FeedForward` with `gelu-approximate`: `net.2(gelu_tanh(net.0.proj(x)))`, 4× wide.
#[derive(Debug, Clone)]
struct FeedForward {
    proj_in: Linear,
    proj_out: Linear,
}

impl FeedForward {
    fn load(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            proj_in: Linear::load(dim, 4 * dim, vb.pp("net").pp(0).pp("proj"))?,
            proj_out: Linear::load(4 * dim, dim, vb.pp("net").pp(2))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.proj_out
            .forward(&gelu_tanh(&self.proj_in.forward(x)?)?)
    }
}

/// `AdaLayerNorm`: `LN(x)·(1 + scale) + shift` with `(scale, shift) = linear(silu(temb))`.
#[derive(Debug, Clone)]
struct AdaLayerNorm {
    linear: Linear,
    norm: LayerNorm,
}

impl AdaLayerNorm {
    /// `silu_temb` is silu(temb), (B, dim): computed once per step for every block.
    fn forward(&self, x: &Tensor, silu_temb: &Tensor) -> Result<Tensor> {
        let emb = self.linear.forward(silu_temb)?.unsqueeze(1)?;
        let halves = emb.chunk(2, D::Minus1)?;
        let (scale, shift) = (&halves[0], &halves[1]);
        self.norm
            .forward(x)?
            .broadcast_mul(&(scale + 1.0)?)?
            .broadcast_add(shift)
    }
}

#[derive(Debug, Clone)]
enum Norm1 {
    Plain(LayerNorm),
    Ada(AdaLayerNorm),
}

/// `BasicTransformerBlock`: norm1 → attention (+ residual) → norm3 → feed-forward (+ residual).
#[derive(Debug, Clone)]
struct Block {
    norm1: Norm1,
    attn1: Attention,
    norm3: LayerNorm,
    ff: FeedForward,
    /// Attends to the vision-language features rather than to its own tokens.
    cross: bool,
}

impl Block {
    fn forward(
        &self,
        x: &Tensor,
        silu_temb: Option<&Tensor>,
        context: &Tensor,
        edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
    ) -> Result<Tensor> {
        let normed = match (&self.norm1, silu_temb) {
            (Norm1::Plain(norm), _) => norm.forward(x)?,
            (Norm1::Ada(norm), Some(temb)) => norm.forward(x, temb)?,
            (Norm1::Ada(_), None) => candle_core::bail!("AdaLayerNorm needs a timestep embedding"),
        };
        let context = self.cross.then_some(context);
        let x = (self.attn1.forward(&normed, context, edit_probs)? + x)?;
        self.ff.forward(&self.norm3.forward(&x)?)? + x
    }
}

/// diffusers' `Timesteps(256, flip_sin_to_cos=True, downscale_freq_shift=1)`: f32 frequencies
/// `exp(−ln(10⁴)·i / 127)`, the embedding `[cos(t·f), sin(t·f)]`.
fn timestep_projection(timestep: i64, device: &candle_core::Device) -> Result<Tensor> {
    const CHANNELS: usize = 256;
    let half = CHANNELS / 2;
    let log_period = -(10_000f64.ln()) as f32;
    let args: Vec<f32> = (0..half)
        .map(|i| ((log_period * i as f32) / (half as f32 - 1.0)).exp() * timestep as f32)
        .collect();
    let emb: Vec<f32> = args
        .iter()
        .map(|a| a.cos())
        .chain(args.iter().map(|a| a.sin()))
        .collect();
    Tensor::from_vec(emb, (1, CHANNELS), device)
}

/// The DiT (`action_head.model`).
#[derive(Debug, Clone)]
pub struct Dit {
    linear_1: Linear,
    linear_2: Linear,
    blocks: Vec<Block>,
    norm_out: LayerNorm,
    proj_out_1: Linear,
    proj_out_2: Linear,
    cfg: DitConfig,
}

impl Dit {
    /// `context_dim` is the width of the features the even blocks cross-attend to.
    pub fn load(cfg: &DitConfig, context_dim: usize, vb: VarBuilder) -> Result<Self> {
        let inner = cfg.inner_dim();
        let embedder = vb.pp("timestep_encoder").pp("timestep_embedder");
        let blocks = (0..cfg.num_layers)
            .map(|i| {
                let vb = vb.pp("transformer_blocks").pp(i);
                let cross = !cfg.is_self_attention(i);
                let context = if cross {
                    cfg.cross_attention_dim.unwrap_or(context_dim)
                } else {
                    inner
                };
                let norm1 = vb.pp("norm1");
                Ok(Block {
                    norm1: Norm1::Ada(AdaLayerNorm {
                        linear: Linear::load(inner, 2 * inner, norm1.pp("linear"))?,
                        norm: bare_layer_norm(inner, 1e-5, &norm1)?,
                    }),
                    attn1: Attention::load(
                        inner,
                        context,
                        cfg.num_attention_heads,
                        cfg.attention_head_dim,
                        cfg.attention_bias,
                        vb.pp("attn1"),
                    )?,
                    norm3: if cfg.norm_elementwise_affine {
                        layer_norm(inner, cfg.norm_eps, vb.pp("norm3"))?
                    } else {
                        bare_layer_norm(inner, cfg.norm_eps, &vb)?
                    },
                    ff: FeedForward::load(inner, vb.pp("ff"))?,
                    cross,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            linear_1: Linear::load(256, inner, embedder.pp("linear_1"))?,
            linear_2: Linear::load(inner, inner, embedder.pp("linear_2"))?,
            blocks,
            norm_out: bare_layer_norm(inner, 1e-6, &vb)?,
            proj_out_1: Linear::load(inner, 2 * inner, vb.pp("proj_out_1"))?,
            proj_out_2: Linear::load(inner, cfg.output_dim, vb.pp("proj_out_2"))?,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &DitConfig {
        &self.cfg
    }

    /// `x` (B, tokens, inner) conditioned on the discrete `timestep`, cross-attending to
    /// `context` (B, T, context_dim). `observer` sees every block's post-softmax attention
    /// (B, heads, tokens, keys), with the block index as its layer. Returns (B, tokens, output_dim).
    pub fn forward(
        &self,
        x: &Tensor,
        context: &Tensor,
        timestep: i64,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        let proj = timestep_projection(timestep, x.device())?;
        let temb = self
            .linear_2
            .forward(&candle_nn::ops::silu(&self.linear_1.forward(&proj)?)?)?;
        let silu_temb = candle_nn::ops::silu(&temb)?;
        let mut x = x.clone();
        for (i, block) in self.blocks.iter().enumerate() {
            x = block.forward(&x, Some(&silu_temb), context, |p| observer.observe(i, p))?;
        }
        // The output norm's modulation is (shift, scale): the reverse of AdaLayerNorm's.
        let emb = self.proj_out_1.forward(&silu_temb)?.unsqueeze(1)?;
        let halves = emb.chunk(2, D::Minus1)?;
        let (shift, scale) = (&halves[0], &halves[1]);
        let x = self
            .norm_out
            .forward(&x)?
            .broadcast_mul(&(scale + 1.0)?)?
            .broadcast_add(shift)?;
        self.proj_out_2.forward(&x)
    }
}

/// `SelfAttentionTransformer` (`action_head.vl_self_attention`): pre-LN self-attention blocks
/// over the backbone features, no final norm.
#[derive(Debug, Clone)]
pub struct Transformer {
    blocks: Vec<Block>,
}

impl Transformer {
    pub fn load(cfg: &TransformerConfig, vb: VarBuilder) -> Result<Self> {
        let dim = cfg.inner_dim();
        let blocks = (0..cfg.num_layers)
            .map(|i| {
                let vb = vb.pp("transformer_blocks").pp(i);
                Ok(Block {
                    norm1: Norm1::Plain(layer_norm(dim, 1e-5, vb.pp("norm1"))?),
                    attn1: Attention::load(
                        dim,
                        dim,
                        cfg.num_attention_heads,
                        cfg.attention_head_dim,
                        cfg.attention_bias,
                        vb.pp("attn1"),
                    )?,
                    norm3: layer_norm(dim, 1e-5, vb.pp("norm3"))?,
                    ff: FeedForward::load(dim, vb.pp("ff"))?,
                    cross: false,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self { blocks })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        for block in &self.blocks {
            x = block.forward(&x, None, &x, Ok)?;
        }
        Ok(x)
    }
}
