//! π0.5 (Physical Intelligence) as lerobot's `PI05Pytorch` computes it, natively in Rust.
//!
//! Follow one observation through the policy:
//! 1. [`Pi05::encode_prefix`] — cameras through SigLIP and the projector, prompt tokens
//!    through the embedding, both through Gemma 2B once, keeping each layer's keys/values;
//! 2. [`Pi05::sample`] — from noise at t = 1, ten Euler steps of the Gemma 300M action
//!    expert (adaRMSNorm conditioned on t) attending to that cache and to the actions;
//! 3. optionally, the expert's attention captured per step ([`vla_core::AttentionCapture`])
//!    for the AutoHorizon crate, or edited ([`vla_core::Intervention`]).
//!
//! What every family shares (the Euler loop, the loader, capture, precision) is `vla-core`'s;
//! what π0 shares with π0.5 (the PaliGemma prefix, the config schema, the checkpoint names, the
//! sampling loop over an [`ActionExpert`], the preprocessing) is public here for `vla-pi0`.

pub mod checkpoint;
pub mod config;
pub mod inputs;
pub mod model;
pub mod pi_core;
pub mod prefix;
pub mod sampler;
pub mod shared;

pub use checkpoint::{Checkpoint, PI05_NAMES};
pub use config::{ModelConfig, PolicyType, Producer, PI05_TYPE};
pub use inputs::RawInputs;
pub use model::Pi05;
pub use pi_core::PiCore;
pub use prefix::{PaliGemma, PrefixCache, PrefixInputs};
pub use sampler::{sample_flow, time_embedding, ActionExpert, Sample};
pub use shared::{PiModel, PiNetwork, PiPolicy};
pub mod network;
pub mod processor;

pub use network::FAMILY;
pub use processor::{Pipeline, TOKENIZER_FILES};
