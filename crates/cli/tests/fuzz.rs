//! Fuzzing the binary's own parsers through `vla horizon --attention FILE`: the `.npy` reader
//! and the `--dump-attention` safetensors reader (both private to the binary). Seeded
//! mutations of valid files (see `tests/fuzz/harness.rs`); every run must exit with a status
//! (no signal, no abort), print no panic, and on failure print exactly one `error: ` line.

mod common;
#[path = "../../../tests/fuzz/harness.rs"]
mod harness;

use std::path::Path;

use harness::{cases, corpus, mutate, mutate_safetensors, run_cases, Outcome, Rng};
use safetensors::tensor::TensorView;

/// A row-stochastic matrix of `rows` rows of `cols`, from the RNG.
fn stochastic(rng: &mut Rng, rows: usize, cols: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows * cols);
    for _ in 0..rows {
        let row: Vec<f32> = (0..cols)
            .map(|_| 0.05 + (rng.below(1000) as f32) / 1000.0)
            .collect();
        let sum: f32 = row.iter().sum();
        out.extend(row.iter().map(|v| v / sum));
    }
    out
}

fn npy_seeds() -> Vec<Vec<u8>> {
    let mut rng = Rng::new(7);
    let matrix = stochastic(&mut rng, 5, 5);
    let capture = stochastic(&mut rng, 2 * 2 * 4, 6);
    vec![
        common::npy_f32(&[5, 5], &matrix),
        common::npy(
            "<f8",
            &[5, 5],
            matrix
                .iter()
                .flat_map(|v| (*v as f64).to_le_bytes())
                .collect(),
        ),
        common::npy_f32(&[2, 2, 4, 6], &capture),
    ]
}

fn dump(steps: &[usize], data: &[f32], shape: Vec<usize>) -> Vec<u8> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    let view = TensorView::new(safetensors::Dtype::F32, shape, &bytes).unwrap();
    let metadata = std::collections::HashMap::from([(
        "captured_steps".to_string(),
        serde_json::to_string(steps).unwrap(),
    )]);
    safetensors::serialize([("attention", view)], Some(metadata)).unwrap()
}

fn dump_seeds() -> Vec<Vec<u8>> {
    let mut rng = Rng::new(8);
    vec![
        dump(
            &[0, 2],
            &stochastic(&mut rng, 2 * 2 * 4, 6), // (steps, layers = 1, heads, p) rows
            vec![2, 1, 2, 4, 6],
        ),
        dump(&[2], &stochastic(&mut rng, 2 * 5, 5), vec![1, 2, 1, 5, 5]),
    ]
}

/// Runs `vla horizon --attention <file>` and checks how it ended.
fn horizon(path: &Path) -> Outcome {
    let out = common::vla_command()
        .args(["horizon", "--attention"])
        .arg(path)
        .output()
        .expect("vla runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.code().is_some(),
        "vla was killed by a signal ({:?}); stderr: {stderr}",
        out.status
    );
    assert!(!stderr.contains("panicked"), "vla panicked: {stderr}");
    if out.status.success() {
        return Outcome::Accepted;
    }
    assert!(
        stderr.starts_with("error: "),
        "failure without an `error: ` line: {stderr:?}"
    );
    Outcome::Rejected(stderr.trim_end().to_string())
}

fn npy_header(shape: &str) -> Vec<u8> {
    let header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}\n");
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out
}

#[test]
fn fuzz_horizon_npy() {
    let seeds = npy_seeds();
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("empty", Vec::new()),
        ("magic only", b"\x93NUMPY".to_vec()),
        ("version 2 cut short", b"\x93NUMPY\x02\x00\xff\xff".to_vec()),
        // Sliced `shape_text[1..close]` with the `)` first: a panic.
        ("shape that closes first", npy_header(")")),
        // Sliced one byte into a multi-byte character: a panic.
        (
            "shape opening with a multi-byte character",
            npy_header("é5, 5)"),
        ),
        // 2^32 × 2^32 f32 elements wrapped to 0 bytes, so an empty body was accepted.
        (
            "shape product overflowing usize",
            npy_header("(4294967296, 4294967296)"),
        ),
        (
            "shape claiming 10^12 elements",
            npy_header("(1000000, 1000000)"),
        ),
        // The dtype was quoted up to the next comma: with `descr` last, the header's newline too.
        ("descr last in the header", {
            let header = "{'fortran_order': False, 'shape': (2, 2), 'descr': '<i4'}\n";
            let mut out = b"\x93NUMPY\x01\x00".to_vec();
            out.extend_from_slice(&(header.len() as u16).to_le_bytes());
            out.extend_from_slice(header.as_bytes());
            out.extend_from_slice(&[0; 16]);
            out
        }),
    ];
    let dir = tempfile::tempdir().unwrap();
    let seed = 0x5eed_0e01;
    let inputs = corpus(seed, cases(600), &seeds, &regressions, |rng| {
        let mut data = mutate(rng, &seeds, |d| d.len().min(128));
        if rng.chance(1, 3) {
            harness::replace_number(rng, &mut data, 128);
        }
        data
    });
    run_cases("cli/vla horizon .npy", seed, inputs, |bytes| {
        // By extension, or (no extension) by content sniffing.
        let name = if bytes.len() % 3 == 0 {
            "attention"
        } else {
            "attention.npy"
        };
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let outcome = horizon(&path);
        std::fs::remove_file(&path).unwrap();
        outcome
    });
}

#[test]
fn fuzz_horizon_dump_attention() {
    let seeds = dump_seeds();
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("header length only", vec![0xff; 8]),
        ("no metadata", {
            let data = vec![0.25f32; 2 * 2 * 4 * 6]; // (2, 1, 2, 4, 6)
            let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
            let view =
                TensorView::new(safetensors::Dtype::F32, vec![2, 1, 2, 4, 6], &bytes).unwrap();
            safetensors::serialize([("attention", view)], None).unwrap()
        }),
        ("captured_steps not a list", {
            let mut d = dump(&[0, 2], &[0.25; 2 * 2 * 4 * 6], vec![2, 1, 2, 4, 6]);
            let text = String::from_utf8_lossy(&d).replace("[0,2]", "[0,-2]");
            d = text.into_bytes();
            d
        }),
        ("zero steps", dump(&[], &[], vec![0, 1, 2, 4, 6])),
    ];
    let dir = tempfile::tempdir().unwrap();
    let seed = 0x5eed_0e02;
    let inputs = corpus(seed, cases(600), &seeds, &regressions, |rng| {
        mutate_safetensors(rng, &seeds)
    });
    run_cases("cli/vla horizon --dump-attention", seed, inputs, |bytes| {
        let name = if bytes.len() % 3 == 0 {
            "attention.bin"
        } else {
            "attention.safetensors"
        };
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let outcome = horizon(&path);
        std::fs::remove_file(&path).unwrap();
        outcome
    });
}
