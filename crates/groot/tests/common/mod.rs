//! The committed tiny GR00T fixture (tools/reference/groot/make_groot_fixture.py) and helpers.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};
use safetensors::{Dtype, SafeTensors};
use vla_groot::{Groot, GrootInputs};
use vla_policy::Precision;

pub fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/groot_tiny")
}

pub fn eagle_config() -> PathBuf {
    fixture().join("eagle/config.json")
}

/// One reference tensor: its shape and values (f32, or integers widened to f64 … as f32 / i64).
pub struct Array {
    pub shape: Vec<usize>,
    pub f32: Vec<f32>,
    pub i64: Vec<i64>,
}

pub fn reference() -> HashMap<String, Array> {
    let bytes = std::fs::read(fixture().join("reference.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            let data = view.data();
            let (f32s, i64s) = match view.dtype() {
                Dtype::F32 => (
                    data.chunks_exact(4)
                        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                        .collect(),
                    Vec::new(),
                ),
                Dtype::I64 => (
                    Vec::new(),
                    data.chunks_exact(8)
                        .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
                        .collect(),
                ),
                Dtype::U8 => (Vec::new(), data.iter().map(|&b| b as i64).collect()),
                other => panic!("{name}: unexpected dtype {other:?}"),
            };
            (
                name,
                Array {
                    shape: view.shape().to_vec(),
                    f32: f32s,
                    i64: i64s,
                },
            )
        })
        .collect()
}

pub fn load(dir: &str) -> Groot {
    Groot::load(
        &fixture().join(dir),
        Some(&eagle_config()),
        Precision::F32,
        &Device::Cpu,
    )
    .unwrap()
}

/// The raw-input contract: the processor's outputs as the reference fed them to the model.
pub fn inputs(reference: &HashMap<String, Array>) -> GrootInputs {
    let pixels = &reference["pixel_values"];
    GrootInputs {
        input_ids: reference["input_ids"]
            .i64
            .iter()
            .map(|&i| i as u32)
            .collect(),
        pixel_values: Tensor::from_vec(pixels.f32.clone(), pixels.shape.as_slice(), &Device::Cpu)
            .unwrap(),
        state: reference["state"].f32.clone(),
        embodiment: reference["embodiment_id"].i64[0] as usize,
    }
}

pub fn noise(reference: &HashMap<String, Array>) -> Tensor {
    let n = &reference["noise"];
    Tensor::from_vec(n.f32.clone(), n.shape.as_slice(), &Device::Cpu).unwrap()
}

pub fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

pub fn max_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len(), "lengths differ");
    got.iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
}
