//! What one fuzz case of the checkpoint loader runs, shared by the seeded tests
//! (`tests/fuzz.rs`) and the libFuzzer targets (`fuzz/`), both with `#[path]`: `Ok` accepted,
//! `Err` the typed error's message (which must be one non-empty line), a panic a finding.
#![allow(dead_code)]

use std::path::Path;

use candle_core::Device;
use vla_core::Precision;
use vla_pi05::{ModelConfig, Pi05};

/// `Pi05::load` of a checkpoint directory (config.json, safetensors, shard index).
pub fn load(dir: &Path) -> Result<(), String> {
    Pi05::load(dir, Precision::F32, &Device::Cpu)
        .map(drop)
        .map_err(|e| e.to_string())
}

/// `ModelConfig::from_json` on the bytes as text (invalid UTF-8 replaced, as a reader would).
pub fn config_json(bytes: &[u8]) -> Result<(), String> {
    ModelConfig::from_json(
        &String::from_utf8_lossy(bytes),
        Path::new("ckpt/config.json"),
    )
    .map(drop)
    .map_err(|e| e.to_string())
}
