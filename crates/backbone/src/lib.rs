//! The PaliGemma backbone of π0.5: the SigLIP vision tower and the Gemma decoder.
//!
//! Everything here is written by hand on top of `candle-core` / `candle-nn` ops rather than taken
//! from `candle-transformers`, because π0.5 needs three things those model files do not offer:
//! attention probabilities that can be observed and edited per layer ([`attention::AttentionObserver`]),
//! decoder layers that attend to an external key/value block (the action expert reading the
//! prefix cache), and adaptive RMSNorm with gated residuals in the same layer type.
//!
//! The CPU kernels these layers run on live in `vla-kernels`; this crate wraps them for
//! candle tensors and falls back to candle's own ops on other devices.
//!
//! Each file mirrors a part of the checkpoint: constructors take a `VarBuilder` positioned at the
//! module's prefix, so `vb.pp("self_attn").pp("q_proj")` reads `…self_attn.q_proj.weight`.

pub mod activation;
pub mod attention;
pub mod gemma;
mod host;
pub mod linear;
pub mod norm;
pub mod rope;
pub mod siglip;

pub use attention::{AttentionObserver, KvBlock, NoObserver};
pub use gemma::{Decoder, DecoderLayer, GateActivation, GatedMlp, GemmaConfig};
pub use siglip::{SiglipConfig, VisionTower};

/// The CPU kernel the linear layers run on this machine and the threads they use, for reports.
pub use vla_kernels::cpu::{cpu_cap, level as cpu_level, CpuLevel};
pub use vla_kernels::dispatch::{kernel_name, threads};
pub use vla_kernels::matmul::many_rows_kernel_name;
/// Call once at start-up for the engine's speed on glibc (see its docs).
pub use vla_kernels::memory::{advise_huge_pages, retain_freed_buffers};
