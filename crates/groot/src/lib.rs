//! NVIDIA GR00T N1.5 as lerobot 0.5.1's `GR00TN15.get_action` computes it, natively in Rust.
//!
//! Follow one observation through the model ([`Groot::sample`]):
//! 1. [`eagle`] — every camera through SigLIP and `mlp1`, spliced into the prompt at its
//!    `<IMG_CONTEXT>` tokens, through the first `select_layer` layers of Qwen3 ([`qwen3`]) and
//!    its final norm: the backbone features;
//! 2. [`action_head`] — `vlln` and the VL self-attention over them, once; the state through its
//!    embodiment's encoder; then 4 Euler steps from the noise (t = 0) to the actions (t = 1),
//!    each velocity the DiT ([`dit`]) over `[state | future tokens | actions]` decoded by the
//!    embodiment's decoder;
//! 3. optionally, every DiT block's attention at the chosen steps ([`GrootCapture`]), the odd
//!    (self-attention) blocks' action rows in the form the horizon code reads
//!    ([`GrootCapture::action_self_attention`]).

pub mod action_head;
pub mod capture;
pub mod config;
pub mod dit;
pub mod eagle;
pub mod inputs;
pub mod model;
pub mod network;
pub mod processor;
pub mod qwen3;

pub use capture::GrootCapture;
pub use config::{EagleConfig, GrootConfig};
pub use inputs::GrootRawInputs;
pub use model::{Encoded, Groot, GrootInputs, GrootSample, GROOT_NAMES};
pub use network::FAMILY;
