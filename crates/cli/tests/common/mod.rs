//! Helpers shared by the binary's integration tests.
#![allow(dead_code)]

use std::process::Command;

/// The `vla` binary under test. `VLA_TEST_RUNNER` (a command and its arguments, split at
/// spaces) runs it through an emulator, as cargo's target runner runs the tests themselves:
/// `tools/cross/test_aarch64.sh` sets both to `qemu-aarch64 -L /usr/aarch64-linux-gnu`.
pub fn vla_command() -> Command {
    let bin = env!("CARGO_BIN_EXE_vla");
    let runner = std::env::var("VLA_TEST_RUNNER").unwrap_or_default();
    let mut words = runner.split_whitespace();
    match words.next() {
        Some(program) => {
            let mut command = Command::new(program);
            command.args(words).arg(bin);
            command
        }
        None => Command::new(bin),
    }
}

/// A `.npy` file: `descr` such as `<f4`, `<f8`, `<i8`, the shape, and the raw little-endian body.
pub fn npy(descr: &str, shape: &[usize], body: Vec<u8>) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let tuple = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {tuple}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend(body);
    out
}

/// A little-endian f32 `.npy` file.
pub fn npy_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    npy(
        "<f4",
        shape,
        data.iter().flat_map(|v| v.to_le_bytes()).collect(),
    )
}

/// The `actions` rows of a `vla infer --json` object.
pub fn json_actions(json: &serde_json::Value) -> Vec<Vec<f64>> {
    json["actions"]
        .as_array()
        .expect("`actions` is an array")
        .iter()
        .map(|row| {
            row.as_array()
                .expect("an action row is an array")
                .iter()
                .map(|v| v.as_f64().expect("an action is a number"))
                .collect()
        })
        .collect()
}

/// The largest |a − b| over two equally long, non-empty action lists
/// (`vla_kernels::test_support::max_abs_diff`): panics on a NaN or an infinity on either side,
/// where a fold with `f32::max` would drop a NaN and pass.
#[track_caller]
pub fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    vla_kernels::test_support::max_abs_diff("actions", a, b) as f32
}
