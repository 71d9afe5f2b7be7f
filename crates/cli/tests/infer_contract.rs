//! The `vla infer --inputs` contract that scripts outside this repository call:
//! `vla infer --model DIR --inputs FILE.safetensors --json --dump-attention OUT --capture-steps S`
//! prints `actions` (chunk × max_action_dim) and `horizon`, and OUT holds `attention`
//! (captured steps, layers, heads, chunk, keys) — checked against lerobot's outputs.

mod common;

use std::path::PathBuf;

use safetensors::SafeTensors;
use vla_kernels::test_support::max_abs_diff;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn f32_tensor(bytes: &[u8], key: &str) -> (Vec<usize>, Vec<f32>) {
    let st = SafeTensors::deserialize(bytes).unwrap();
    let view = st.tensor(key).unwrap();
    (
        view.shape().to_vec(),
        view.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
    )
}

#[test]
fn raw_inputs_contract_matches_the_reference() {
    let dir = fixture("tiny_bf16_3cam");
    let out = tempfile::tempdir().unwrap();
    let dump = out.path().join("attention.safetensors");
    let output = common::vla_command()
        .args(["infer", "--model"])
        .arg(dir.join("checkpoint"))
        .arg("--inputs")
        .arg(dir.join("reference.safetensors"))
        .args(["--json", "--capture-steps", "0,2,9", "--dump-attention"])
        .arg(&dump)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();

    let reference = std::fs::read(dir.join("reference.safetensors")).unwrap();
    let (_, expected_actions) = f32_tensor(&reference, "actions");
    let actions: Vec<f32> = json["actions"]
        .as_array()
        .unwrap()
        .iter()
        .inspect(|row| assert_eq!(row.as_array().unwrap().len(), 32))
        .flat_map(|row| {
            row.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect::<Vec<_>>()
        })
        .collect();
    assert_eq!(actions.len(), 10 * 32);
    let action_diff = max_abs_diff("actions", &actions, &expected_actions);
    assert!(action_diff <= 1e-4, "actions differ by {action_diff:e}");
    let horizon = json["horizon"].as_u64().unwrap();
    assert!((1..=10).contains(&horizon));

    // Steps 0, 2 and 9 of the reference's all-step capture (steps, layers, heads, chunk, keys).
    let (ref_shape, ref_attention) = f32_tensor(&reference, "attention");
    let (shape, attention) = f32_tensor(&std::fs::read(&dump).unwrap(), "attention");
    assert_eq!(
        shape,
        vec![3, ref_shape[1], ref_shape[2], ref_shape[3], ref_shape[4]]
    );
    let block = ref_shape[1..].iter().product::<usize>();
    for (i, step) in [0usize, 2, 9].into_iter().enumerate() {
        let ours = &attention[i * block..(i + 1) * block];
        let theirs = &ref_attention[step * block..(step + 1) * block];
        let diff = max_abs_diff(&format!("attention at step {step}"), ours, theirs);
        assert!(diff <= 1e-5, "step {step}: attention differs by {diff:e}");
    }
    assert!(
        !out.path().join(".attention.safetensors.partial").exists(),
        "temporary file left behind"
    );
}
