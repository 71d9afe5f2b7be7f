//! What every model family of the engine stands on: the flow-matching Euler loop over a
//! family's [`VelocityField`], the memory-mapped checkpoint loader with typed errors naming
//! file and tensor ([`weights`]), the action self-attention a denoising step records
//! ([`AttentionCapture`], laid over the reference's key slots by [`KeyLayout`]), the
//! [`Precision`] weights are held in, the raw-inputs file reader ([`tensor_file`]), seeded
//! noise, lerobot's feature entries, and the family seam ([`family`]) through which the robot
//! layer, the command line and the server drive any family without naming it.
//!
//! No family lives here: π0.5 is `vla-pi05`, π0 is `vla-pi0` (on π0.5's shared code), GR00T
//! N1.5 is `vla-groot`, which depends on no other family.

pub mod capture;
pub mod error;
pub mod family;
pub mod features;
pub mod flow;
pub mod noise;
pub mod precision;
pub mod rtc;
pub mod tensor_file;
pub mod weights;

pub use capture::{AttentionCapture, Intervention, KeyLayout, StepSelection};
pub use error::{CheckpointError, PolicyError, Result};
pub use family::{Family, FamilyPolicy, Network};
pub use flow::{integrate, SampleOptions, Trajectory, VelocityField};
pub use precision::Precision;
pub use rtc::{RtcGuide, RtcSettings, Schedule};
pub use tensor_file::{read_input_file, TensorFile};

/// Call once at start-up for the engine's speed on glibc (see its docs).
pub use vla_backbone::retain_freed_buffers;
/// The CPU's kernel level, which [`Precision::for_cpu`] decides on.
pub use vla_backbone::{cpu_level, CpuLevel};

/// The tensor device type, re-exported so a controller needs no direct candle dependency.
pub use candle_core::Device;
