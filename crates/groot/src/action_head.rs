//! GR00T's flow-matching action head (`FlowmatchingActionHead`): `vlln` + self-attention over
//! the backbone features (once per observation), the embodiment-specific state encoder, action
//! encoder and decoder, and the velocity of the noisy actions from the DiT over the tokens
//! `[state (1) | future tokens | actions]`.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::{LayerNorm, VarBuilder};
use vla_backbone::linear::Linear;
use vla_backbone::AttentionObserver;

use crate::config::ActionHeadConfig;
use crate::dit::{layer_norm, Dit, Transformer};

/// `CategorySpecificLinear`: one (in, out) matrix and bias per embodiment, `x @ W[e] + b[e]`.
#[derive(Debug, Clone)]
struct CategoryLinear {
    w: Tensor,
    b: Tensor,
}

impl CategoryLinear {
    fn load(embodiments: usize, input: usize, output: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            w: vb.get((embodiments, input, output), "W")?,
            b: vb.get((embodiments, output), "b")?,
        })
    }

    /// Embodiment `e`'s layer, as a `Linear` (weight stored out × in) for the GEMM kernels.
    fn select(&self, e: usize) -> Result<Linear> {
        let w = self.w.get(e)?.t()?.contiguous()?;
        Ok(Linear::new(w, Some(self.b.get(e)?)))
    }
}

/// `CategorySpecificMLP`: `layer2(relu(layer1(x)))`.
#[derive(Debug, Clone)]
struct CategoryMlp {
    layer1: CategoryLinear,
    layer2: CategoryLinear,
}

impl CategoryMlp {
    fn load(e: usize, input: usize, hidden: usize, output: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            layer1: CategoryLinear::load(e, input, hidden, vb.pp("layer1"))?,
            layer2: CategoryLinear::load(e, hidden, output, vb.pp("layer2"))?,
        })
    }

    fn select(&self, e: usize) -> Result<[Linear; 2]> {
        Ok([self.layer1.select(e)?, self.layer2.select(e)?])
    }
}

fn mlp_forward(layers: &[Linear; 2], x: &Tensor) -> Result<Tensor> {
    layers[1].forward(&layers[0].forward(x)?.relu()?)
}

/// lerobot's `SinusoidalPositionalEncoding` of one discrete timestep, width `dim`:
/// `[sin(t·f), cos(t·f)]` with f32 frequencies `exp(−i · ln(10⁴)/(dim/2))`. (1, dim).
fn timestep_encoding(timestep: i64, dim: usize, device: &candle_core::Device) -> Result<Tensor> {
    let half = dim / 2;
    let step = 10_000f32.ln() / half as f32;
    let args: Vec<f32> = (0..half)
        .map(|i| timestep as f32 * (-(i as f32) * step).exp())
        .collect();
    let enc: Vec<f32> = args
        .iter()
        .map(|a| a.sin())
        .chain(args.iter().map(|a| a.cos()))
        .collect();
    Tensor::from_vec(enc, (1, dim), device)
}

/// The action head's weights for one embodiment, ready for the denoising loop.
pub struct Embodied {
    state_encoder: [Linear; 2],
    w1: Linear,
    w2: Linear,
    w3: Linear,
    decoder: [Linear; 2],
}

pub struct ActionHead {
    vlln: Option<LayerNorm>,
    vl_self_attention: Option<Transformer>,
    state_encoder: CategoryMlp,
    action_w1: CategoryLinear,
    action_w2: CategoryLinear,
    action_w3: CategoryLinear,
    action_decoder: CategoryMlp,
    /// (future tokens, width) and, with `add_pos_embed`, (max_seq_len, width): in f32.
    future_tokens: Tensor,
    position_embedding: Option<Tensor>,
    pub(crate) dit: Dit,
    cfg: ActionHeadConfig,
}

impl ActionHead {
    /// `vb` points at `action_head`.
    pub fn load(cfg: &ActionHeadConfig, vb: VarBuilder) -> Result<Self> {
        let (e, w, hidden) = (
            cfg.max_num_embodiments,
            cfg.input_embedding_dim,
            cfg.hidden_size,
        );
        let vl = cfg.backbone_embedding_dim;
        let (vlln, vl_self_attention) = if cfg.use_vlln {
            (
                Some(layer_norm(vl, 1e-5, vb.pp("vlln"))?),
                Some(Transformer::load(
                    &cfg.vl_self_attention_cfg,
                    vb.pp("vl_self_attention"),
                )?),
            )
        } else {
            (None, None)
        };
        let encoder = vb.pp("action_encoder");
        let position_embedding = if cfg.add_pos_embed {
            Some(
                vb.pp("position_embedding")
                    .get((cfg.max_seq_len, w), "weight")?
                    .to_dtype(DType::F32)?,
            )
        } else {
            None
        };
        Ok(Self {
            vlln,
            vl_self_attention,
            state_encoder: CategoryMlp::load(
                e,
                cfg.max_state_dim,
                hidden,
                w,
                vb.pp("state_encoder"),
            )?,
            action_w1: CategoryLinear::load(e, cfg.action_dim, w, encoder.pp("W1"))?,
            action_w2: CategoryLinear::load(e, 2 * w, w, encoder.pp("W2"))?,
            action_w3: CategoryLinear::load(e, w, w, encoder.pp("W3"))?,
            action_decoder: CategoryMlp::load(
                e,
                hidden,
                hidden,
                cfg.action_dim,
                vb.pp("action_decoder"),
            )?,
            future_tokens: vb
                .pp("future_tokens")
                .get((cfg.num_target_vision_tokens, w), "weight")?
                .to_dtype(DType::F32)?,
            position_embedding,
            dit: Dit::load(&cfg.diffusion_model_cfg, vl, vb.pp("model"))?,
            cfg: cfg.clone(),
        })
    }

    /// `vlln` and the VL self-attention over the backbone features (1, T, width).
    pub fn vl_features(&self, backbone_features: &Tensor) -> Result<Tensor> {
        match (&self.vlln, &self.vl_self_attention) {
            (Some(norm), Some(attn)) => attn.forward(&norm.forward(backbone_features)?),
            _ => Ok(backbone_features.clone()),
        }
    }

    /// Embodiment `e`'s layers, taken out of the (embodiments, in, out) tensors once.
    pub fn embodied(&self, e: usize) -> Result<Embodied> {
        Ok(Embodied {
            state_encoder: self.state_encoder.select(e)?,
            w1: self.action_w1.select(e)?,
            w2: self.action_w2.select(e)?,
            w3: self.action_w3.select(e)?,
            decoder: self.action_decoder.select(e)?,
        })
    }

    /// The state token (1, 1, width) of the normalised, padded `state` (1, 1, max_state_dim).
    pub fn state_token(&self, layers: &Embodied, state: &Tensor) -> Result<Tensor> {
        mlp_forward(&layers.state_encoder, state)
    }

    /// The discrete timestep of Euler step `step`: `int(step / steps · buckets)`, as Python
    /// computes it in doubles.
    pub fn timestep(&self, step: usize) -> i64 {
        let steps = self.cfg.num_inference_timesteps as f64;
        ((step as f64 / steps) * self.cfg.num_timestep_buckets as f64) as i64
    }

    /// The predicted velocity (1, horizon, action_dim) of the noisy `actions` at `timestep`.
    pub fn velocity(
        &self,
        layers: &Embodied,
        state_token: &Tensor,
        vl: &Tensor,
        actions: &Tensor,
        timestep: i64,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        let (b, horizon, _) = actions.dims3()?;
        let w = self.cfg.input_embedding_dim;
        let a_emb = layers.w1.forward(actions)?;
        let tau = timestep_encoding(timestep, w, actions.device())?
            .unsqueeze(0)?
            .broadcast_as((b, horizon, w))?;
        let x = Tensor::cat(&[&a_emb, &tau.contiguous()?], 2)?;
        let x = candle_nn::ops::silu(&layers.w2.forward(&x)?)?;
        let mut action_tokens = layers.w3.forward(&x)?;
        if let Some(table) = &self.position_embedding {
            action_tokens = action_tokens.broadcast_add(&table.narrow(0, 0, horizon)?)?;
        }
        let future = self.future_tokens.unsqueeze(0)?.broadcast_as((
            b,
            self.cfg.num_target_vision_tokens,
            w,
        ))?;
        let tokens = Tensor::cat(&[state_token, &future.contiguous()?, &action_tokens], 1)?;
        let out = self.dit.forward(&tokens, vl, timestep, observer)?;
        let pred = mlp_forward(&layers.decoder, &out)?;
        let tokens_len = pred.dims()[1];
        pred.narrow(1, tokens_len - horizon, horizon)
    }

    pub fn config(&self) -> &ActionHeadConfig {
        &self.cfg
    }
}
