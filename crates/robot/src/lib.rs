//! The robot-facing layer of the engine: everything a Rust robot controller (or `vla`) needs,
//! from one dependency.
//!
//! * [`RobotPolicy`] — camera frames by name, the instruction and the raw joint state in; the
//!   checkpoint's own preprocessing and normalisation, the model (π0.5 or GR00T N1.5, as the
//!   checkpoint's config says: [`Family`]), actions in the robot's units out. It implements autohorizon's [`ChunkPolicy`], so a [`ChunkRunner`] hands out
//!   one action per control tick and re-plans when the executed prefix is used up.
//! * [`strategy_chunk`] — the one place that turns a sampled chunk into what a horizon
//!   strategy decides on (the captured attention, the samples), for `vla infer`, `vla serve`
//!   and the controller alike.
//! * [`Model`] — the network of either family behind one interface (raw inputs, encode once,
//!   sample with capture), for `vla infer --inputs` and `vla bench`.
//! * [`OpenpiPolicy`] — the policy behind openpi's websocket protocol (`vla-server`), for a
//!   controller that hosts the server itself.
//!
//! No Python, no async runtime.

pub mod camera_map;
pub mod chunk;
pub mod family;
pub mod openpi;
pub mod policy;

pub use camera_map::CameraMap;
pub use chunk::{horizon_attention, mean_of_samples, sample_chunks, strategy_chunk, SampledChunks};
pub use family::{family_of, Model, FAMILIES};
pub use openpi::{model_name, OpenpiPolicy};
pub use policy::{RobotChunk, RobotPolicy};
pub use vla_core::family::{
    Encoded, Family, LoadOptions, ModelInputs, ModelSample, Network, Observation, PolicySpec,
    RawModelInputs,
};
pub use vla_pi05::TOKENIZER_FILES;

pub use autohorizon::runner::{ChunkPolicy, ChunkRunner};
pub use autohorizon::strategy::{ChunkRequest, HorizonStrategy, PredictedChunk, Strategy};
pub use vla_core::{
    cpu_level, retain_freed_buffers, AttentionCapture, CpuLevel, Device, Intervention, PolicyError,
    Precision, StepSelection,
};
pub use vla_preprocess::{load_image, PromptFormat, RgbImage};
pub use vla_server::{ServeConfig, Server, ShutdownHandle};
