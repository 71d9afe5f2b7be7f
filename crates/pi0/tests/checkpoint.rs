//! π0 checkpoints that differ from the fixtures: a missing tensor is a one-line error naming
//! the file and the tensor; the older `time_mlp_*` names load as lerobot loads them.

mod common;

use candle_core::{Device, Tensor};
use common::{fixture, flat, load};
use vla_core::{Precision, SampleOptions};
use vla_pi0::Pi0;

/// The fixture's checkpoint with its tensors edited, in a temporary directory.
fn edited_checkpoint(
    edit: impl FnOnce(&mut std::collections::HashMap<String, Tensor>),
) -> tempfile::TempDir {
    let source = fixture("pi0_f32_1cam").join("checkpoint");
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(source.join("config.json"), dir.path().join("config.json")).unwrap();
    let mut tensors =
        candle_core::safetensors::load(source.join("model.safetensors"), &Device::Cpu).unwrap();
    edit(&mut tensors);
    candle_core::safetensors::save(&tensors, dir.path().join("model.safetensors")).unwrap();
    dir
}

/// A π0 file without one of π0's own tensors is an error naming the file and the tensor —
/// π0's name, not the older one it would also accept.
#[test]
fn a_missing_pi0_tensor_is_named_with_its_file() {
    for name in ["model.state_proj.weight", "model.action_time_mlp_in.weight"] {
        let dir = edited_checkpoint(|tensors| assert!(tensors.remove(name).is_some()));
        let e = Pi0::load(dir.path(), Precision::F32, &Device::Cpu)
            .err()
            .expect("loading fails")
            .to_string();
        let file = dir.path().join("model.safetensors").display().to_string();
        assert!(e.contains(&format!("`{name}`")) && e.contains(&file), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }
}

/// π0.5-style `time_mlp_*` names for the action-time MLP are read as lerobot's loader reads
/// them (`_fix_pytorch_state_dict_keys`): the same actions, bit for bit.
#[test]
fn older_time_mlp_names_load_as_lerobot_loads_them() {
    let dir = edited_checkpoint(|tensors| {
        let names: Vec<String> = tensors
            .keys()
            .filter(|k| k.contains("action_time_mlp"))
            .cloned()
            .collect();
        assert_eq!(names.len(), 4);
        for name in names {
            let tensor = tensors.remove(&name).unwrap();
            tensors.insert(name.replace("action_time_mlp", "time_mlp"), tensor);
        }
    });
    let (model, inputs) = load("pi0_f32_1cam");
    let renamed = Pi0::load(dir.path(), Precision::F32, &Device::Cpu).expect("renamed loads");
    let noise = inputs.noise.clone().expect("fixture carries noise");
    let options = SampleOptions::default();
    let a = model
        .sample_actions(&inputs.inputs, &noise, &options)
        .unwrap();
    let b = renamed
        .sample_actions(&inputs.inputs, &noise, &options)
        .unwrap();
    assert_eq!(flat(&a.actions), flat(&b.actions));
}
