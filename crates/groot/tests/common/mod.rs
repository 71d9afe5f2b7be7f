//! The committed GR00T fixtures (tools/reference/groot/make_groot_fixture.py) and helpers.
//! `fixture()`, `reference()` and `load()` are the tiny one (`groot_tiny`); the `_in` / `_from`
//! forms take any fixture directory (`fixture_dir("groot_small_alt")`).
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use safetensors::{Dtype, SafeTensors};
use vla_core::Precision;
use vla_groot::{Groot, GrootInputs};

/// `tests/fixtures/NAME`.
pub fn fixture_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

pub fn fixture() -> PathBuf {
    fixture_dir("groot_tiny")
}

pub fn eagle_config() -> PathBuf {
    fixture().join("eagle/config.json")
}

/// One reference tensor: its shape and values (F32 in `f32`, F64 in `f64`, I64 and U8 in `i64`;
/// the other vectors empty).
pub struct Array {
    pub shape: Vec<usize>,
    pub f32: Vec<f32>,
    pub f64: Vec<f64>,
    pub i64: Vec<i64>,
}

pub fn reference() -> HashMap<String, Array> {
    read_tensors(&fixture().join("reference.safetensors"))
}

/// Every tensor of a safetensors file (F32, F64, I64 or U8).
pub fn read_tensors(path: &Path) -> HashMap<String, Array> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            let data = view.data();
            let mut array = Array {
                shape: view.shape().to_vec(),
                f32: Vec::new(),
                f64: Vec::new(),
                i64: Vec::new(),
            };
            match view.dtype() {
                Dtype::F32 => {
                    array.f32 = data
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                        .collect()
                }
                Dtype::F64 => {
                    array.f64 = data
                        .chunks_exact(8)
                        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                        .collect()
                }
                Dtype::I64 => {
                    array.i64 = data
                        .chunks_exact(8)
                        .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
                        .collect()
                }
                Dtype::U8 => array.i64 = data.iter().map(|&b| b as i64).collect(),
                other => panic!("{}: {name}: unexpected dtype {other:?}", path.display()),
            }
            (name, array)
        })
        .collect()
}

pub fn load(dir: &str) -> Groot {
    load_from(&fixture(), dir, Precision::F32)
}

/// A fixture's `layout` (`isaac` or `lerobot`) with the fixture's own Eagle config.
pub fn load_from(fixture: &Path, layout: &str, precision: Precision) -> Groot {
    Groot::load(
        &fixture.join(layout),
        Some(&fixture.join("eagle/config.json")),
        precision,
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

/// max |got − want| in f64 (both sides widened exactly), the workspace's one comparison:
/// panics when the lengths differ, both are empty, or a value on either side is NaN or
/// infinite — a fold with `max` would drop a NaN (`max(x, NaN)` is `x`). Its own tests:
/// `vla_kernels::test_support`.
pub use vla_kernels::test_support::max_abs_diff;

/// [`max_abs_diff`] of two f32 slices, as f32.
#[track_caller]
pub fn max_diff(got: &[f32], want: &[f32]) -> f32 {
    max_abs_diff("max_diff", got, want) as f32
}
