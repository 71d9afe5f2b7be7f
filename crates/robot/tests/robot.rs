//! The controller-facing facade on the committed demo checkpoint: strategies get what they
//! ask for, and the uncertainty baseline's K samples cost one prefix pass.

use std::path::PathBuf;

use vla_robot::{ChunkRequest, ChunkRunner, Device, Observation, Precision, RobotPolicy, Strategy};

fn demo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../weights/demo")
}

fn observation() -> Observation {
    let frame = vla_robot::load_image(demo().join("example.png")).unwrap();
    Observation {
        images: vec![("base_0_rgb".into(), frame)],
        prompt: "pick up the red block".into(),
        state: Some(vec![0.1, -0.2, 0.0, 0.3, 0.0, 0.0, 0.5, 0.0]),
    }
}

#[test]
fn uncertainty_samples_share_one_prefix_pass_and_the_mean_chunk_is_executed() {
    let policy = RobotPolicy::load(&demo(), None, Precision::F32, &Device::Cpu).unwrap();
    let strategy: Strategy = "uncertainty:0.5:4".parse().unwrap();
    let mut runner = ChunkRunner::new(policy, strategy);
    let first = runner.step(&observation()).unwrap();
    assert_eq!(
        runner.policy().model().encode_passes(),
        1,
        "4 samples must cost one prefix pass"
    );

    // The same request through the policy directly: 4 different samples, actions = their mean.
    let mut policy = RobotPolicy::load(&demo(), None, Precision::F32, &Device::Cpu).unwrap();
    let request = ChunkRequest {
        capture_step: None,
        samples: 4,
    };
    let chunk = policy
        .predict_chunk(&observation(), &request, None)
        .unwrap();
    assert_eq!(policy.model().encode_passes(), 1);
    assert_eq!(chunk.samples.len(), 4);
    assert_ne!(chunk.samples[0], chunk.samples[1]);
    for (i, mean) in chunk.actions.iter().enumerate() {
        let expected: f32 = chunk.samples.iter().map(|s| s[i]).sum::<f32>() / 4.0;
        assert!((mean - expected).abs() < 1e-5);
    }
    // The runner executed the mean chunk's first action.
    assert_eq!(first.len(), chunk.action_dim);
    for (a, b) in first.iter().zip(&chunk.actions[..chunk.action_dim]) {
        assert!(
            (a - b).abs() < 1e-5,
            "runner executed {first:?}, mean chunk starts {:?}",
            &chunk.actions[..7]
        );
    }
}

#[test]
fn autohorizon_in_the_loop_replans_after_its_horizon() {
    let policy = RobotPolicy::load(&demo(), None, Precision::F32, &Device::Cpu).unwrap();
    let mut runner = ChunkRunner::new(policy, "autohorizon".parse::<Strategy>().unwrap());
    let obs = observation();
    for _ in 0..60 {
        runner.step(&obs).unwrap();
    }
    let record = runner.record();
    let horizons = record.horizons();
    assert!(!horizons.is_empty());
    assert!(horizons.iter().all(|&h| (1..=50).contains(&h)));
    // Every chunk but the last was executed up to its horizon, then the runner re-planned.
    let executed: usize = horizons[..horizons.len() - 1].iter().sum();
    assert!(executed < 60 && executed + horizons[horizons.len() - 1] >= 60);
    assert_eq!(runner.policy().model().encode_passes(), horizons.len());
}

#[test]
fn unknown_camera_and_wrong_state_are_errors() {
    let mut policy = RobotPolicy::load(&demo(), None, Precision::F32, &Device::Cpu).unwrap();
    let mut obs = observation();
    obs.images[0].0 = "top_cam".into();
    let error = policy
        .predict_chunk(&obs, &ChunkRequest::PLAIN, None)
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("unknown camera `top_cam`") && error.contains("base_0_rgb"),
        "{error}"
    );
    let mut obs = observation();
    obs.state = Some(vec![0.0; 3]);
    let error = policy
        .predict_chunk(&obs, &ChunkRequest::PLAIN, None)
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("state has 3 values, this checkpoint expects 8"),
        "{error}"
    );
}

#[test]
fn checkpoint_without_tokenizer_says_where_to_get_one() {
    let tmp = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(demo()).unwrap() {
        let path = entry.unwrap().path();
        if path.file_name().unwrap() != "tokenizer.json" {
            std::fs::copy(&path, tmp.path().join(path.file_name().unwrap())).unwrap();
        }
    }
    assert_says_no_tokenizer(tmp.path());
    // Pointing at a tokenizer elsewhere works.
    let tokenizer = demo().join("tokenizer.json");
    assert!(RobotPolicy::load(tmp.path(), Some(&tokenizer), Precision::F32, &Device::Cpu).is_ok());
}

/// The tokenizer is looked for before the weights are read: a checkpoint without one says so
/// even when its weights would not load (a user learns it before a 14 GB download is read).
#[test]
fn a_missing_tokenizer_is_reported_before_the_weights_load() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::copy(demo().join("config.json"), tmp.path().join("config.json")).unwrap();
    std::fs::write(tmp.path().join("model.safetensors"), b"not weights").unwrap();
    assert_says_no_tokenizer(tmp.path());
}

fn assert_says_no_tokenizer(dir: &std::path::Path) {
    let error = RobotPolicy::load(dir, None, Precision::F32, &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(
        error.contains("has no tokenizer.json: pass --tokenizer PATH"),
        "{error}"
    );
}
