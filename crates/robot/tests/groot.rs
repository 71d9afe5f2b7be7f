//! GR00T N1.5 through the robot-facing layer, on the committed tiny fixture
//! (tools/reference/groot/make_groot_fixture.py): a LeRobot-layout checkpoint with the
//! processors lerobot 0.5.1 saves beside it. Camera frames, the task and the raw state in;
//! actions in the robot's units out, as lerobot's pre- and postprocessor and model compute
//! them; and the same policy driven by a ChunkRunner with AutoHorizon, as a controller does.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;
use vla_kernels::test_support::max_abs_diff;
use vla_robot::{
    ChunkRequest, ChunkRunner, Device, LoadOptions, Observation, Precision, RgbImage, RobotPolicy,
    Strategy,
};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/groot_tiny")
}

fn reference() -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixture().join("reference.safetensors"), &Device::Cpu).unwrap()
}

fn floats(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn load() -> RobotPolicy {
    let options = LoadOptions {
        tokenizer: Some(fixture().join("eagle")),
        ..LoadOptions::default()
    };
    RobotPolicy::load_with(
        &fixture().join("lerobot"),
        &options,
        Precision::F32,
        &Device::Cpu,
    )
    .unwrap()
}

/// The frames, task and raw state lerobot's processor started from (the fixture's cameras
/// are `front` and `wrist`).
fn observation(reference: &HashMap<String, Tensor>) -> Observation {
    let frame = |i: usize| {
        let t = &reference[&format!("frame{i}")];
        let (h, w, _) = t.dims3().unwrap();
        let data = t.flatten_all().unwrap().to_vec1::<u8>().unwrap();
        RgbImage::from_hwc(w, h, data).unwrap()
    };
    Observation {
        // Given in the other order and by short name: the policy sorts them as lerobot does.
        images: vec![("wrist".into(), frame(1)), ("front".into(), frame(0))],
        prompt: "pick up the red block".into(),
        state: Some(floats(&reference["robot_state"])),
    }
}

#[test]
fn frames_task_and_state_give_lerobots_actions_in_the_robots_units() {
    let reference = reference();
    let mut policy = load();
    assert_eq!(policy.model().family(), vla_groot::FAMILY.name);
    assert!(
        policy.load_warnings().is_empty(),
        "{:?}",
        policy.load_warnings()
    );
    let spec = policy.spec().clone();
    assert_eq!(spec.action_dim, 4, "the postprocessor's env_action_dim");
    assert_eq!(spec.required_state_dim, Some(5), "the stats' length");
    assert_eq!(spec.chunk_size, 16);

    let noise = reference["noise"].clone();
    let chunk = policy
        .predict_chunk(&observation(&reference), &ChunkRequest::PLAIN, Some(noise))
        .unwrap();
    let want = floats(&reference["robot_actions"]);
    let diff = max_abs_diff("GR00T robot actions", &chunk.actions, &want);
    println!("GR00T robot actions vs lerobot's pipeline: max |Δ| {diff:.2e}");
    assert!(diff <= 1e-4, "max |Δ| {diff:e}");
    // The constant action dimension (min = max) comes back as its min, as lerobot returns it.
    assert!(chunk.actions.chunks_exact(4).all(|row| row[2] == 0.0));
}

#[test]
fn a_chunk_runner_with_autohorizon_drives_groot_from_its_action_self_attention() {
    let reference = reference();
    let policy = load();
    let strategy: Strategy = "autohorizon".parse().unwrap();
    let mut runner = ChunkRunner::new(policy, strategy);
    let observation = observation(&reference);
    for _ in 0..20 {
        let action = runner.step(&observation).unwrap();
        assert_eq!(action.len(), 4);
        assert!(action.iter().all(|a| a.is_finite()));
    }
    let horizons = runner.record().horizons();
    assert!(horizons.len() >= 2, "20 ticks re-plan at least once");
    assert!(
        horizons.iter().all(|&h| (1..=16).contains(&h)),
        "{horizons:?}"
    );
    assert_eq!(
        runner.policy().model().encode_passes(),
        horizons.len(),
        "one backbone pass per chunk"
    );
}

#[test]
fn the_capture_is_the_self_attention_blocks_action_rows_over_state_future_and_actions() {
    let reference = reference();
    let mut policy = load();
    let request = ChunkRequest {
        capture_step: Some(2),
        samples: 1,
    };
    let chunk = policy
        .predict_chunk(
            &observation(&reference),
            &request,
            Some(reference["noise"].clone()),
        )
        .unwrap();
    let capture = chunk.attention.expect("step 2 captured");
    // (steps 4, self blocks 2, heads 4, 49 tokens, 49 tokens) in the reference.
    let (self_blocks, heads, tokens, horizon) = (2, 4, 49, 16);
    assert_eq!(capture.shape(), [1, self_blocks, heads, horizon, tokens]);
    let all = floats(&reference["self_attention"]);
    let step_block = self_blocks * heads * tokens * tokens;
    let step2 = &all[2 * step_block..3 * step_block];
    // The reference's action rows of each (block, head), in the capture's order.
    let want: Vec<f32> = step2
        .chunks_exact(tokens * tokens)
        .flat_map(|rows| rows[(tokens - horizon) * tokens..].iter().copied())
        .collect();
    let diff = max_abs_diff("captured action rows", &capture.weights, &want);
    println!("captured action rows vs lerobot's self-attention: max |Δ| {diff:.2e}");
    assert!(diff <= 1e-5, "max |Δ| {diff:e}");
    // GR00T's cross-attention rides along for dumps.
    let (name, shape, _) = &chunk.extra_attention[0];
    assert_eq!(name, "cross_attention");
    assert_eq!(shape[..4], [1, 2, 4, 49]);
}

#[test]
fn a_missing_camera_or_state_is_refused_with_a_reason() {
    let reference = reference();
    let mut policy = load();
    let mut one_camera = observation(&reference);
    one_camera.images.truncate(1);
    let err = policy
        .predict_chunk(&one_camera, &ChunkRequest::PLAIN, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing: front"), "{err}");
    let mut no_state = observation(&reference);
    no_state.state = None;
    let err = policy
        .predict_chunk(&no_state, &ChunkRequest::PLAIN, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("state"), "{err}");
    let mut short_state = observation(&reference);
    short_state.state = Some(vec![0.0; 3]);
    let err = policy
        .predict_chunk(&short_state, &ChunkRequest::PLAIN, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("expects 5"), "{err}");
}

#[test]
fn an_isaac_layout_checkpoint_says_what_the_robot_path_needs() {
    let err = RobotPolicy::load(
        &fixture().join("isaac"),
        Some(&fixture().join("eagle")),
        Precision::F32,
        &Device::Cpu,
    )
    .err()
    .expect("refused")
    .to_string();
    assert!(
        err.contains("Isaac-GR00T") && err.contains("--inputs"),
        "{err}"
    );
}
