//! π0 (Physical Intelligence) as lerobot 0.6.1's `PI0Pytorch` computes it, natively in Rust.
//!
//! Follow one observation through the policy:
//! 1. [`Pi0::encode`] — the PaliGemma prefix exactly as π0.5's ([`vla_pi05::PaliGemma`]: cameras
//!    through SigLIP and the projector, the prompt through the embedding, both through Gemma
//!    once), then the state token: `state_proj(state)` through the action expert's layers,
//!    attending to the prefix and to itself. It reads neither the actions nor the time, so its
//!    keys and values are the same at every denoising step and are computed once, beside the
//!    prefix cache;
//! 2. [`Pi0::sample`] — from noise at t = 1, ten Euler steps of the action expert (plain
//!    RMSNorm, no adaRMS): each action token is `action_time_mlp_out(silu(action_time_mlp_in(
//!    [action_in_proj(x_t), sincos(t)])))` and attends to the prefix, the state token and
//!    every action — lerobot's suffix masks (`att_masks` 1 for the state, 1 then 0s for the
//!    actions) say exactly that;
//! 3. optionally, the action queries' attention captured per step over the logical keys
//!    `[image slots | token slots | state | actions]` ([`vla_core::AttentionCapture`]).

pub mod config;
pub mod inputs;
pub mod model;
pub mod network;
pub mod processor;
pub mod suffix;

pub use config::PI0_TYPE;
pub use inputs::{Pi0Inputs, RawInputs};
pub use model::Pi0;
pub use network::FAMILY;
pub use suffix::Pi0Encoded;
