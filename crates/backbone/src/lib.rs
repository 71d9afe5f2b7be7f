//! The PaliGemma backbone of π0.5: the SigLIP vision tower and the Gemma decoder.
//!
//! Everything here is written by hand on top of `candle-core` / `candle-nn` ops rather than taken
//! from `candle-transformers`, because π0.5 needs three things those model files do not offer:
//! attention probabilities that can be observed and edited per layer ([`attention::AttentionObserver`]),
//! decoder layers that attend to an external key/value block (the action expert reading the
//! prefix cache), and adaptive RMSNorm with gated residuals in the same layer type.
//!
//! Each file mirrors a part of the checkpoint: constructors take a `VarBuilder` positioned at the
//! module's prefix, so `vb.pp("self_attn").pp("q_proj")` reads `…self_attn.q_proj.weight`.

pub mod activation;
#[cfg(target_arch = "x86_64")]
mod amx;
pub mod attention;
mod attention_cpu;
pub mod gemma;
mod host;
pub mod linear;
pub mod matmul;
pub mod memory;
pub mod norm;
pub mod rope;
pub mod siglip;

pub use attention::{AttentionObserver, KvBlock, NoObserver};
pub use gemma::{Decoder, DecoderLayer, GemmaConfig};
pub use siglip::{SiglipConfig, VisionTower};
