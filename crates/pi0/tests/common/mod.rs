//! What the π0 tests share: the fixtures tools/reference/make_pi0_fixtures.py wrote.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use vla_core::tensor_file::TensorFile;
use vla_core::Precision;
use vla_pi0::{Pi0, RawInputs};
use vla_pi05::ActionExpert;

pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

/// An f32 tensor of the fixture's reference file, read by the engine's own raw-input reader.
pub fn reference(name: &str, key: &str) -> (Vec<usize>, Vec<f32>) {
    let path = fixture(name).join("reference.safetensors");
    let data = std::fs::read(&path).expect("fixture readable");
    TensorFile::parse(&path, &data)
        .and_then(|file| file.f32s(key, None))
        .unwrap_or_else(|e| panic!("{key}: {e}"))
}

pub fn load(name: &str) -> (Pi0, RawInputs) {
    let device = Device::Cpu;
    let model = Pi0::load(&fixture(name).join("checkpoint"), Precision::F32, &device)
        .expect("checkpoint loads");
    let n = model.config().max_state_dim;
    let inputs = RawInputs::load(&fixture(name).join("reference.safetensors"), n, &device)
        .expect("inputs load");
    (model, inputs)
}

pub fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}
