//! π0 through the command line, against lerobot 0.6.1 on the fixtures
//! tools/reference/make_pi0_fixtures.py wrote with `PI0Policy.save_pretrained`:
//!
//! * the raw-input contract, `vla infer --model DIR --inputs FILE --json --dump-attention OUT`,
//!   FILE holding `image0…`, `image_mask0…`, `tokens`, `token_mask`, `state` (1, max_state_dim)
//!   and `noise`: lerobot's `sample_actions` actions and its expert attention (the state key
//!   among the keys), and `vla horizon` reading that dump to the horizon `vla infer` printed;
//! * frames + prompt + raw state (`--image`, `--prompt`, `--state`): lerobot's whole pipeline
//!   (its processors, `predict_action_chunk`, un-normalisation) in the robot's units;
//! * `vla bench` names the family.

mod common;

use std::path::{Path, PathBuf};

use common::{json_actions, max_diff, npy_f32};
use vla_core::tensor_file::TensorFile;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn tensor(path: &Path, key: &str) -> (Vec<usize>, Vec<f32>) {
    let data = std::fs::read(path).unwrap();
    TensorFile::parse(path, &data)
        .and_then(|file| file.f32s(key, None))
        .unwrap_or_else(|e| panic!("{key}: {e}"))
}

fn run(args: &[&std::ffi::OsStr]) -> serde_json::Value {
    let out = common::vla_command().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON output")
}

fn flat_actions(json: &serde_json::Value) -> Vec<f32> {
    json_actions(json)
        .into_iter()
        .flatten()
        .map(|v| v as f32)
        .collect()
}

#[test]
fn raw_inputs_contract_and_its_dump_match_lerobot() {
    for name in ["pi0_f32_3cam_masked", "pi0_bf16_2cam"] {
        let dir = fixture(name);
        let reference = dir.join("reference.safetensors");
        let tmp = tempfile::tempdir().unwrap();
        let dump = tmp.path().join("attention.safetensors");
        let json = run(&[
            "infer".as_ref(),
            "--model".as_ref(),
            dir.join("checkpoint").as_os_str(),
            "--inputs".as_ref(),
            reference.as_os_str(),
            "--json".as_ref(),
            "--capture-steps".as_ref(),
            "all".as_ref(),
            "--dump-attention".as_ref(),
            dump.as_os_str(),
        ]);
        let (_, want) = tensor(&reference, "actions");
        let diff = max_diff(&flat_actions(&json), &want);
        eprintln!("{name}: vla infer --inputs actions max |Δ| = {diff:e}");
        assert!(diff <= 1e-4, "{name}: actions differ by {diff:e}");

        let (ref_shape, ref_attention) = tensor(&reference, "attention");
        let (shape, attention) = tensor(&dump, "attention");
        assert_eq!(shape, ref_shape);
        let diff = vla_kernels::test_support::max_abs_diff("attention", &attention, &ref_attention);
        eprintln!("{name}: dumped attention max |Δ| = {diff:e}");
        assert!(diff <= 1e-5, "{name}: attention differs by {diff:e}");

        // `vla horizon` on the dump decides what `vla infer` decided (both read step 2).
        let horizon = run(&[
            "horizon".as_ref(),
            "--attention".as_ref(),
            dump.as_os_str(),
            "--json".as_ref(),
        ]);
        assert_eq!(horizon["horizon"], json["horizon"], "{name}: {horizon}");
        let chunk = ref_shape[3] as u64;
        let h = json["horizon"].as_u64().expect("a horizon");
        assert!((1..=chunk).contains(&h), "{name}: horizon {h}");
    }
}

#[test]
fn frames_prompt_and_raw_state_match_lerobots_pipeline() {
    let dir = fixture("pi0_f32_1cam");
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("meta.json")).unwrap()).unwrap();
    let pipeline = &meta["pipeline"];
    let task = pipeline["task"].as_str().unwrap();
    let image = format!(
        "{}={}",
        pipeline["camera"].as_str().unwrap(),
        dir.join(pipeline["frame"].as_str().unwrap()).display()
    );
    let reference = dir.join("pipeline.safetensors");
    let (_, state) = tensor(&reference, "state");
    let state: Vec<String> = state.iter().map(|v| v.to_string()).collect();
    let state = format!("--state={}", state.join(","));
    let (shape, noise) = tensor(&reference, "noise");
    let tmp = tempfile::tempdir().unwrap();
    let noise_file = tmp.path().join("noise.npy");
    std::fs::write(&noise_file, npy_f32(&shape[1..], &noise)).unwrap();
    let json = run(&[
        "infer".as_ref(),
        "--model".as_ref(),
        dir.join("checkpoint").as_os_str(),
        "--tokenizer".as_ref(),
        dir.join("tokenizer.json").as_os_str(),
        "--image".as_ref(),
        image.as_ref(),
        "--prompt".as_ref(),
        task.as_ref(),
        state.as_ref(),
        "--noise".as_ref(),
        noise_file.as_os_str(),
        "--json".as_ref(),
    ]);
    let (want_shape, want) = tensor(&reference, "actions");
    let got = flat_actions(&json);
    assert_eq!(got.len(), want_shape.iter().product::<usize>());
    let diff = max_diff(&got, &want);
    eprintln!("pi0_f32_1cam: frames + prompt + state, max |vla infer − lerobot| = {diff:e}");
    assert!(diff <= 1e-4, "actions differ from lerobot's by {diff:e}");
}

#[test]
fn bench_names_the_family() {
    let dir = fixture("pi0_f32_1cam");
    let json = run(&[
        "bench".as_ref(),
        "--model".as_ref(),
        dir.join("checkpoint").as_os_str(),
        "--inputs".as_ref(),
        dir.join("reference.safetensors").as_os_str(),
        "--runs".as_ref(),
        "1".as_ref(),
        "--json".as_ref(),
    ]);
    assert_eq!(json["family"], "π0", "{json}");
}

/// `family_of` tells π0 from π0.5 by lerobot's `type`.
#[test]
fn the_config_type_picks_the_family() {
    let family = |name: &str| {
        vla_robot::family_of(&fixture(name).join("checkpoint"))
            .unwrap()
            .name
    };
    assert_eq!(family("pi0_f32_1cam"), "π0");
    assert_eq!(family("tiny_f32_1cam"), "π0.5");
}

/// The controller library runs π0 as it runs π0.5: `RobotPolicy` (the checkpoint's own
/// processors) under a `ChunkRunner` with AutoHorizon re-plans after each executed prefix.
#[test]
fn a_controller_runs_pi0_under_autohorizon() {
    use vla_robot::{ChunkRunner, Device, Observation, Precision, RobotPolicy, Strategy};
    let dir = fixture("pi0_f32_1cam");
    let tokenizer = dir.join("tokenizer.json");
    let policy = RobotPolicy::load(
        &dir.join("checkpoint"),
        Some(&tokenizer),
        Precision::F32,
        &Device::Cpu,
    )
    .unwrap();
    assert_eq!(policy.model().family(), "π0");
    let (action_dim, state_dim) = (policy.action_dim(), policy.required_state_dim());
    assert_eq!((action_dim, state_dim), (7, Some(8)));
    let frame = vla_robot::load_image(dir.join("base_0_rgb.png")).unwrap();
    let mut runner = ChunkRunner::new(policy, "autohorizon".parse::<Strategy>().unwrap());
    for tick in 0..8 {
        let observation = Observation {
            images: vec![("base_0_rgb".into(), frame.clone())],
            prompt: "pick up the red block".into(),
            state: Some(vec![0.1 * tick as f32; 8]),
        };
        let action = runner.step(&observation).unwrap();
        assert_eq!(action.len(), action_dim);
        assert!(action.iter().all(|a| a.is_finite()), "{action:?}");
    }
    let horizons = runner.record().horizons();
    assert!(
        horizons.len() >= 2,
        "8 ticks over chunks of 6: {horizons:?}"
    );
    assert!(horizons.iter().all(|h| (1..=6).contains(h)), "{horizons:?}");
}

/// What `vla serve` runs per request, the openpi adapter over `RobotPolicy`, serves π0: an
/// openpi observation (HWC uint8 frame, state, prompt) gets the chunk `vla infer --seed`
/// gives for the same inputs, with AutoHorizon's execution horizon.
#[test]
fn the_openpi_server_policy_serves_pi0_as_vla_infer_computes_it() {
    use vla_robot::{OpenpiPolicy, Precision, RobotPolicy, Strategy};
    use vla_server::{NdArray, ServedPolicy, WireObservation};
    let dir = fixture("pi0_f32_1cam");
    let tokenizer = dir.join("tokenizer.json");
    let checkpoint = dir.join("checkpoint");
    let policy = RobotPolicy::load(
        &checkpoint,
        Some(&tokenizer),
        Precision::F32,
        &vla_robot::Device::Cpu,
    )
    .unwrap();
    let strategy: Strategy = "autohorizon".parse().unwrap();
    let name = vla_robot::model_name(&checkpoint);
    let dir_name = checkpoint.display().to_string();
    let mut served = OpenpiPolicy::new(policy, strategy, name, dir_name, 7);
    let png = dir.join("base_0_rgb.png");
    let frame = vla_robot::load_image(&png).unwrap();
    let state = [0.3f32, -0.2, 0.1, 0.0, 0.5, -0.4, 0.2, 0.9];
    let obs = WireObservation::new()
        .with(
            "observation.images.base_0_rgb",
            NdArray::from_u8(vec![frame.height, frame.width, 3], frame.data.clone()).unwrap(),
        )
        .with(
            "observation.state",
            NdArray::from_f32(vec![8], &state).unwrap(),
        )
        .with("prompt", "pick up the red block");
    let reply = served.infer(&obs).unwrap();
    assert_eq!((reply.chunk_size, reply.action_dim), (6, 7));
    let csv: Vec<String> = state.iter().map(|v| v.to_string()).collect();
    let image = format!("base_0_rgb={}", png.display());
    let state_arg = format!("--state={}", csv.join(","));
    let json = run(&[
        "infer".as_ref(),
        "--model".as_ref(),
        checkpoint.as_os_str(),
        "--tokenizer".as_ref(),
        tokenizer.as_os_str(),
        "--image".as_ref(),
        image.as_ref(),
        "--prompt".as_ref(),
        "pick up the red block".as_ref(),
        state_arg.as_ref(),
        "--seed".as_ref(),
        "7".as_ref(),
        "--json".as_ref(),
    ]);
    let diff = max_diff(&reply.actions, &flat_actions(&json));
    assert!(
        diff <= 1e-6,
        "served chunk differs from vla infer --seed 7 by {diff:e}"
    );
    assert_eq!(
        json["horizon"].as_u64(),
        Some(reply.execution_horizon as u64)
    );
}
