//! Bad checkpoints and bad inputs are typed errors that say what is wrong, never panics.

mod common;

use std::path::Path;

use candle_core::{Device, Tensor};
use common::{eagle_config, fixture, inputs, load, noise, reference};
use vla_core::{PolicyError, Precision, StepSelection};
use vla_groot::Groot;

fn open(dir: &Path) -> Result<Groot, PolicyError> {
    Groot::load(dir, Some(&eagle_config()), Precision::F32, &Device::Cpu)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
}

#[test]
fn a_missing_tensor_is_named_with_the_index_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("isaac");
    copy_dir(&fixture().join("isaac"), &dir);
    // Drop one tensor from its shard (and so from the files the index lists).
    let index: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("model.safetensors.index.json")).unwrap(),
    )
    .unwrap();
    let victim = "action_head.model.transformer_blocks.1.attn1.to_q.weight";
    let shard = dir.join(index["weight_map"][victim].as_str().unwrap());
    let bytes = std::fs::read(&shard).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let kept: Vec<_> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| n != victim)
        .collect();
    std::fs::write(&shard, safetensors::serialize(kept, None).unwrap()).unwrap();

    let message = open(&dir).err().expect("a missing tensor").to_string();
    assert!(
        message.contains("model.safetensors.index.json"),
        "{message}"
    );
    assert!(
        message.contains(&format!("missing tensor `{victim}`")),
        "{message}"
    );
}

#[test]
fn a_pi05_checkpoint_is_not_taken_for_groot() {
    let dir = fixture().join("../tiny_f32_1cam/checkpoint");
    let message = open(&dir).err().expect("not GR00T").to_string();
    assert!(message.contains("config.json"), "{message}");
    // Its config.json is not a GR00T config; with a GR00T one the tensors are what is wrong.
    let tmp = tempfile::tempdir().unwrap();
    copy_dir(&dir, tmp.path());
    std::fs::copy(
        fixture().join("isaac/config.json"),
        tmp.path().join("config.json"),
    )
    .unwrap();
    let message = open(tmp.path()).err().expect("not GR00T").to_string();
    assert!(message.contains("no GR00T N1.5 tensors"), "{message}");
    assert!(
        message.contains("`_groot_model.action_head.` or `action_head.`"),
        "{message}"
    );
}

#[test]
fn a_lerobot_checkpoint_without_its_base_model_says_what_to_fetch() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("lerobot");
    copy_dir(&fixture().join("lerobot"), &dir);
    let config = std::fs::read_to_string(dir.join("config.json")).unwrap();
    let config = config.replace("\"../isaac\"", "\"nvidia/GR00T-N1.5-3B\"");
    std::fs::write(dir.join("config.json"), config).unwrap();
    let message = open(&dir).err().expect("no base model").to_string();
    assert!(
        message.contains("base_model_path `nvidia/GR00T-N1.5-3B`"),
        "{message}"
    );
}

#[test]
fn settings_the_model_does_not_compute_are_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("isaac");
    copy_dir(&fixture().join("isaac"), &dir);
    let config = std::fs::read_to_string(dir.join("config.json")).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&config).unwrap();
    json["action_head_cfg"]["diffusion_model_cfg"]["positional_embeddings"] = "sinusoidal".into();
    std::fs::write(dir.join("config.json"), json.to_string()).unwrap();
    let message = open(&dir).err().expect("unsupported").to_string();
    assert!(
        message.contains("positional_embeddings `sinusoidal`"),
        "{message}"
    );
    assert!(message.contains("config.json"), "{message}");
}

#[test]
fn bad_inputs_are_input_errors() {
    let reference = reference();
    let model = load("isaac");
    let good = inputs(&reference);
    let noise = noise(&reference);
    let run = |inputs: &vla_groot::GrootInputs, noise: &Tensor| match model.sample(
        inputs,
        noise,
        &StepSelection::None,
    ) {
        Err(PolicyError::Input(message)) => message,
        Err(other) => panic!("not an input error: {other}"),
        Ok(_) => panic!("accepted"),
    };

    let mut short_state = good.clone();
    short_state.state.pop();
    assert!(run(&short_state, &noise).contains("state has 11 values, the model takes 12"));

    let mut embodiment = good.clone();
    embodiment.embodiment = 4;
    assert!(run(&embodiment, &noise).contains("embodiment id 4 is out of range"));

    let mut token = good.clone();
    token.input_ids[3] = 100_000;
    assert!(run(&token, &noise).contains("token id 100000 is outside the vocabulary"));

    let mut one_camera = good.clone();
    one_camera.pixel_values = good.pixel_values.narrow(0, 0, 1).unwrap();
    assert!(run(&one_camera, &noise).contains("32 <IMG_CONTEXT> tokens, 1 camera(s) need 16"));

    let mut small = good.clone();
    small.pixel_values =
        Tensor::zeros((2, 3, 28, 28), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(run(&small, &noise).contains("expected (cameras, 3, 56, 56)"));

    let wrong_noise = noise.narrow(1, 0, 8).unwrap();
    assert!(run(&good, &wrong_noise).contains("noise is [1, 8, 6], expected [B, 16, 6]"));
}
