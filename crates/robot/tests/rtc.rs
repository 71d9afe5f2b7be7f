//! `RobotPolicy::predict_chunk_guided` against lerobot 0.6.1's RTC runtime
//! (`RTCInferenceEngine`, driven without threads by tools/reference/make_rtc_fixtures.py) on the
//! lerobot_pipeline checkpoint: a relative-action policy, so the remainder in the robot's units
//! is re-anchored on the second observation's state and normalised before it guides chunk 2.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;
use vla_core::rtc::{RtcSettings, Schedule};
use vla_kernels::test_support::max_abs_diff;
use vla_robot::{
    load_image, ChunkRequest, Device, LoadOptions, Observation, Precision, RobotPolicy,
};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn floats(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn a_robot_unit_remainder_guides_as_lerobots_runtime_does() {
    let pipe: HashMap<String, Tensor> =
        candle_core::safetensors::load(fixture("rtc").join("pipeline.safetensors"), &Device::Cpu)
            .unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("rtc").join("meta.json")).unwrap())
            .unwrap();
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
    policy.rtc = RtcSettings {
        execution_horizon: 4,
        schedule: Schedule::Exp,
        max_guidance_weight: 5.0,
    };
    let frames = fixture("rtc").join("pipeline");
    let observation = Observation {
        images: vec![
            ("top".into(), load_image(frames.join("top_2.png")).unwrap()),
            (
                "a_front".into(),
                load_image(frames.join("a_front_2.png")).unwrap(),
            ),
        ],
        prompt: meta["pipeline"]["prompt"].as_str().unwrap().into(),
        state: Some(floats(&pipe["obs2.state"])),
    };
    let case = "engine_exp_d3_h4_g5";
    // The runtime cuts the remainder to the execution horizon (4 rows).
    let remainder = floats(&pipe[&format!("{case}.remainder.robot")]);
    let remainder = &remainder[..4 * 5];
    let noise = pipe["chunk2.noise"].clone();
    let chunk = policy
        .predict_chunk_guided(
            &observation,
            &ChunkRequest::PLAIN,
            Some(noise),
            Some((remainder, 3)),
        )
        .unwrap();
    let want = floats(&pipe[&format!("{case}.chunk2.robot")]);
    let diff = max_abs_diff(case, &chunk.actions, &want);
    eprintln!("{case}: max |RobotPolicy − lerobot| = {diff:e}");
    assert!(diff <= 1e-4, "{diff:e}");

    // A remainder that is not rows of this robot's 5 actions is refused.
    let e = policy
        .predict_chunk_guided(
            &observation,
            &ChunkRequest::PLAIN,
            None,
            Some((&remainder[..7], 3)),
        )
        .expect_err("refused");
    assert!(
        e.to_string()
            .contains("expected rows of this checkpoint's 5 actions"),
        "{e}"
    );
}
