//! Shared helpers for tests against the reference fixtures in `tests/fixtures`, which
//! `tools/reference/make_parity_fixture.py` produced by running lerobot's PI05Pytorch.
#![allow(dead_code)]

use std::path::PathBuf;

use safetensors::SafeTensors;

pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

/// An f32 tensor of the reference file, with its shape.
pub fn reference_f32(name: &str, key: &str) -> (Vec<usize>, Vec<f32>) {
    read_f32(&fixture(name).join("reference.safetensors"), key)
}

/// An f32 tensor of any safetensors file, with its shape.
pub fn read_f32(path: &std::path::Path, key: &str) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(path).expect("fixture readable");
    let st = SafeTensors::deserialize(&bytes).expect("fixture is safetensors");
    let view = st
        .tensor(key)
        .unwrap_or_else(|_| panic!("fixture tensor {key} present"));
    let values = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    (view.shape().to_vec(), values)
}

/// max |a − b| (`vla_kernels::test_support::max_abs_diff`): panics on a NaN or an infinity on
/// either side, a length mismatch or two empty slices, where a fold with `f32::max` would drop
/// a NaN and pass.
#[track_caller]
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    vla_kernels::test_support::max_abs_diff("max_abs_diff", a, b) as f32
}
