//! Camera frames of other sizes, a task and a raw state -> actions in the robot's units, as
//! each producer computes them end to end (tools/reference/make_pipeline_fixtures.py):
//!
//! * lerobot_pipeline: a lerobot >= 0.5.1 fine-tune, saved by lerobot: cameras not in
//!   alphabetical order (one not given), frames resized inside the model, QUANTILES stats,
//!   relative actions with the gripper absolute, the tied embedding saved as lm_head only.
//! * openpi_pipeline: an openpi conversion: the converter's 5-field config (action_horizon
//!   10, openpi's three camera slots), stats for two robots, openpi_client's resize, the
//!   `pi05_libero` prompt (no state), PaliGemma-like SentencePiece tokenizer.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;
use vla_kernels::test_support::max_abs_diff;
use vla_robot::{
    load_image, ChunkRequest, Device, LoadOptions, Observation, Precision, PromptFormat,
    RobotPolicy,
};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn reference(dir: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(dir.join("reference.safetensors"), &Device::Cpu).unwrap()
}

fn floats(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// max |a − b|, panicking on a NaN or an infinity on either side or a length mismatch.
#[track_caller]
fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    max_abs_diff("actions", a, b) as f32
}

const TASK: &str = "put the_red block\nin the bowl  ";

fn run(dir: &Path, options: &LoadOptions, images: &[(&str, &str)], state: Vec<f32>) -> Vec<f32> {
    let mut policy = RobotPolicy::load_with(
        &dir.join("checkpoint"),
        options,
        Precision::F32,
        &Device::Cpu,
    )
    .unwrap();
    let observation = Observation {
        images: images
            .iter()
            .map(|(camera, file)| (camera.to_string(), load_image(dir.join(file)).unwrap()))
            .collect(),
        prompt: TASK.into(),
        state: Some(state),
    };
    let noise = reference(dir)["noise"].clone();
    let chunk = policy
        .predict_chunk(&observation, &ChunkRequest::PLAIN, Some(noise))
        .unwrap();
    chunk.actions
}

#[test]
fn lerobot_fine_tune_runs_as_lerobot_runs_it() {
    let dir = fixture("lerobot_pipeline");
    let reference = reference(&dir);
    let options = LoadOptions {
        tokenizer: Some(dir.join("tokenizer.json")),
        ..LoadOptions::default()
    };
    let state = floats(&reference["state"]);
    let images = [
        ("top", "top.png"),
        ("observation.images.a_front", "a_front.png"),
    ];
    let got = run(&dir, &options, &images, state.clone());
    let want = floats(&reference["actions"]);
    assert_eq!(got.len(), 12 * 5, "chunk 12 × 5 robot joints");
    let diff = max_diff(&got, &want);
    eprintln!("lerobot pipeline: max |actions - lerobot| = {diff:e}");
    assert!(diff <= 1e-4, "actions differ from lerobot's by {diff}");

    // Relative actions were turned back into positions: the first four joints carry the
    // state, the gripper does not. Without the state added they would be far off.
    let offsets: Vec<f32> = got
        .chunks_exact(5)
        .flat_map(|step| {
            let state = &state;
            (0..5).map(move |j| step[j] - if j < 4 { state[j] } else { 0.0 })
        })
        .collect();
    assert!(
        max_diff(&offsets, &want) > 0.05,
        "the state must have been added"
    );
}

#[test]
fn openpi_conversion_runs_as_openpi_runs_it() {
    let dir = fixture("openpi_pipeline");
    let reference = reference(&dir);
    let state = floats(&reference["state"]);
    let images = [
        ("base_0_rgb", "base.png"),
        ("left_wrist_0_rgb", "wrist.png"),
    ];
    let options = LoadOptions {
        asset_id: Some("libero".into()),
        prompt_format: PromptFormat::TaskOnly,
        ..LoadOptions::default()
    };
    let got = run(&dir, &options, &images, state.clone());
    let want = floats(&reference["actions"]);
    assert_eq!(
        got.len(),
        10 * 7,
        "action_horizon 10 × the robot's 7 action dims"
    );
    let diff = max_diff(&got, &want);
    eprintln!("openpi pipeline: max |actions - openpi| = {diff:e}");
    assert!(diff <= 1e-4, "actions differ from openpi's by {diff}");

    // The prompt format matters, and it is the user's to choose: the default one (state in
    // the prompt) gives other actions.
    let default_format = LoadOptions {
        asset_id: Some("libero".into()),
        ..LoadOptions::default()
    };
    let other = run(&dir, &default_format, &images, state);
    assert!(max_diff(&other, &want) > 1e-3);
}

#[test]
fn openpi_conversion_with_two_robots_needs_an_asset_id() {
    let dir = fixture("openpi_pipeline").join("checkpoint");
    let err = RobotPolicy::load_with(&dir, &LoadOptions::default(), Precision::F32, &Device::Cpu)
        .err()
        .expect("two robots' stats and no asset id must be refused")
        .to_string();
    assert!(
        err.contains("--asset-id") && err.contains("libero") && err.contains("other_robot"),
        "{err}"
    );
}

#[test]
fn relative_actions_need_the_state() {
    let dir = fixture("lerobot_pipeline");
    let options = LoadOptions {
        tokenizer: Some(dir.join("tokenizer.json")),
        ..LoadOptions::default()
    };
    let mut policy = RobotPolicy::load_with(
        &dir.join("checkpoint"),
        &options,
        Precision::F32,
        &Device::Cpu,
    )
    .unwrap();
    let observation = Observation {
        images: vec![("top".into(), load_image(dir.join("top.png")).unwrap())],
        prompt: TASK.into(),
        state: None,
    };
    let err = policy
        .predict_chunk(&observation, &ChunkRequest::PLAIN, None)
        .expect_err("no state")
        .to_string();
    assert!(err.contains("relative to the robot state"), "{err}");
}

/// A lerobot bf16 fine-tune: lerobot's own bf16 cast keeps the vision path and the norms in
/// f32, so one file holds both dtypes; compared in f32 on the stored values.
#[test]
fn lerobot_mixed_bf16_checkpoint_runs_as_lerobot_runs_it() {
    let dir = fixture("lerobot_bf16_mixed");
    let reference = reference(&dir);
    let options = LoadOptions {
        tokenizer: Some(fixture("lerobot_pipeline").join("tokenizer.json")),
        ..LoadOptions::default()
    };
    let state = floats(&reference["state"]);
    let got = run(&dir, &options, &[("base_0_rgb", "base.png")], state);
    let want = floats(&reference["actions"]);
    let diff = max_diff(&got, &want);
    eprintln!("lerobot bf16+f32 checkpoint: max |actions - lerobot| = {diff:e}");
    assert!(diff <= 1e-4, "actions differ from lerobot's by {diff}");
}
