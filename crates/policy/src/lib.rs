//! π0.5 (Physical Intelligence) as lerobot's `PI05Pytorch` computes it, natively in Rust.
//!
//! Follow one observation through the policy:
//! 1. [`Pi05::encode_prefix`] — cameras through SigLIP and the projector, prompt tokens
//!    through the embedding, both through Gemma 2B once, keeping each layer's keys/values;
//! 2. [`Pi05::sample`] — from noise at t = 1, ten Euler steps of the Gemma 300M action
//!    expert (adaRMSNorm conditioned on t) attending to that cache and to the actions;
//! 3. optionally, the expert's attention captured per step ([`AttentionCapture`]) for the
//!    AutoHorizon crate, or edited ([`Intervention`]).

pub mod capture;
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod inputs;
pub mod model;
pub mod prefix;
pub mod sampler;

pub use capture::{AttentionCapture, Intervention, StepSelection};
pub use checkpoint::Checkpoint;
pub use config::{ModelConfig, Producer};
pub use error::{CheckpointError, PolicyError, Result};
pub use inputs::{read_input_file, RawInputs, TensorFile};
pub use model::{Pi05, Precision};
pub use prefix::{KeyLayout, PrefixCache, PrefixInputs};
pub use sampler::{integrate, Sample, SampleOptions, Trajectory, VelocityField};
pub mod noise;

/// Call once at start-up for the engine's speed on glibc (see its docs).
pub use vla_backbone::retain_freed_buffers;
/// The CPU's kernel level, which [`Precision::for_cpu`] decides on.
pub use vla_backbone::{cpu_level, CpuLevel};

/// The tensor device type, re-exported so a controller needs no direct candle dependency.
pub use candle_core::Device;
