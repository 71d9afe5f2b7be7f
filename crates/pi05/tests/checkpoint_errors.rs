//! A bad checkpoint is an error that names the file and the tensor — never a panic.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::Device;
use common::fixture;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use vla_core::{CheckpointError, PolicyError, Precision};
use vla_pi05::Pi05;

const SOURCE: &str = "tiny_f32_1cam";
const Q_PROJ: &str =
    "model.paligemma_with_expert.gemma_expert.model.layers.1.self_attn.q_proj.weight";

/// A copy of the tiny checkpoint whose tensors pass through `edit` (name, dtype, shape, bytes).
fn edited_checkpoint(
    edit: impl Fn(&str, Dtype, Vec<usize>, Vec<u8>) -> Option<(Dtype, Vec<usize>, Vec<u8>)>,
) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let source = fixture(SOURCE).join("checkpoint");
    std::fs::copy(source.join("config.json"), dir.path().join("config.json")).unwrap();
    let bytes = std::fs::read(source.join("model.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut kept: HashMap<String, (Dtype, Vec<usize>, Vec<u8>)> = HashMap::new();
    for (name, view) in st.tensors() {
        if let Some(t) = edit(
            &name,
            view.dtype(),
            view.shape().to_vec(),
            view.data().to_vec(),
        ) {
            kept.insert(name, t);
        }
    }
    let views: Vec<(String, TensorView)> = kept
        .iter()
        .map(|(name, (dtype, shape, data))| {
            (
                name.clone(),
                TensorView::new(*dtype, shape.clone(), data).unwrap(),
            )
        })
        .collect();
    let path = dir.path().join("model.safetensors");
    std::fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
    let dir_path = dir.path().to_path_buf();
    (dir, dir_path)
}

fn load_error(dir: &Path) -> String {
    match Pi05::load(dir, Precision::F32, &Device::Cpu) {
        Ok(_) => panic!("{} loaded but should not have", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn missing_tensor_names_file_and_tensor() {
    let (_tmp, dir) = edited_checkpoint(|name, d, s, b| (name != Q_PROJ).then_some((d, s, b)));
    let message = load_error(&dir);
    assert!(message.contains("model.safetensors"), "{message}");
    assert!(
        message.contains(&format!("missing tensor `{Q_PROJ}`")),
        "{message}"
    );
}

#[test]
fn misshaped_tensor_names_tensor_and_both_shapes() {
    let (_tmp, dir) = edited_checkpoint(|name, d, s, b| {
        if name == Q_PROJ {
            // Same bytes, rows and columns swapped: (64, 48) → (48, 64).
            Some((d, vec![s[1], s[0]], b))
        } else {
            Some((d, s, b))
        }
    });
    let message = load_error(&dir);
    assert!(
        message.contains(&format!(
            "tensor `{Q_PROJ}` has shape [48, 64], expected [64, 48]"
        )),
        "{message}"
    );
    assert!(message.contains("model.safetensors"), "{message}");
}

#[test]
fn wrong_dtype_names_tensor_and_dtype() {
    let (_tmp, dir) = edited_checkpoint(|name, d, s, b| {
        if name == Q_PROJ {
            Some((Dtype::I32, s, b))
        } else {
            Some((d, s, b))
        }
    });
    let message = load_error(&dir);
    assert!(
        message.contains(&format!(
            "tensor `{Q_PROJ}` has dtype I32, expected F32, BF16 or F16"
        )),
        "{message}"
    );
}

#[test]
fn truncated_weights_file_is_rejected_with_its_path() {
    let (_tmp, dir) = edited_checkpoint(|_, d, s, b| Some((d, s, b)));
    let path = dir.join("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 1000]).unwrap();
    let message = load_error(&dir);
    assert!(message.contains(&path.display().to_string()), "{message}");
    assert!(
        message.contains("not a valid safetensors file"),
        "{message}"
    );
}

#[test]
fn non_safetensors_file_is_rejected_with_its_path() {
    let (_tmp, dir) = edited_checkpoint(|_, d, s, b| Some((d, s, b)));
    let path = dir.join("model.safetensors");
    std::fs::write(&path, b"PK\x03\x04 this is a zip archive, not safetensors").unwrap();
    let message = load_error(&dir);
    assert!(
        message.starts_with(&path.display().to_string()),
        "{message}"
    );
    assert!(
        message.contains("not a valid safetensors file"),
        "{message}"
    );
}

#[test]
fn unknown_variant_names_config_and_variant() {
    let (_tmp, dir) = edited_checkpoint(|_, d, s, b| Some((d, s, b)));
    let config_path = dir.join("config.json");
    let mut config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&config_path).unwrap()).unwrap();
    // The name is only looked up where no "architecture" block gives the sizes.
    config["action_expert_variant"] = "gemma_7b".into();
    config["architecture"]
        .as_object_mut()
        .unwrap()
        .remove("expert");
    std::fs::write(&config_path, config.to_string()).unwrap();
    let error = Pi05::load(&dir, Precision::F32, &Device::Cpu)
        .err()
        .expect("unknown variant must fail");
    assert!(matches!(
        error,
        PolicyError::Checkpoint(CheckpointError::UnknownVariant { .. })
    ));
    let message = error.to_string();
    assert!(message.contains("config.json"), "{message}");
    assert!(
        message.contains("unknown action_expert_variant `gemma_7b`"),
        "{message}"
    );
}

#[test]
fn directory_without_weights_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        fixture(SOURCE).join("checkpoint/config.json"),
        dir.path().join("config.json"),
    )
    .unwrap();
    let message = load_error(dir.path());
    assert!(
        message.contains("no model.safetensors or model.safetensors.index.json"),
        "{message}"
    );
}

#[test]
fn foreign_safetensors_is_not_mistaken_for_pi05() {
    let (_tmp, dir) = edited_checkpoint(|name, d, s, b| {
        Some((d, s, b)).filter(|_| name.contains("action_in_proj"))
    });
    let message = load_error(&dir);
    assert!(message.contains("no π0.5 tensors"), "{message}");
}

#[test]
fn sharded_checkpoint_loads_and_reports_missing_shard_tensors_against_the_index() {
    // Split the tiny checkpoint in two shards with an index, as the hub stores large models.
    let source = fixture(SOURCE).join("checkpoint");
    let bytes = std::fs::read(source.join("model.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(source.join("config.json"), dir.path().join("config.json")).unwrap();
    let (mut first, mut second) = (Vec::new(), Vec::new());
    let mut weight_map = serde_json::Map::new();
    for (name, view) in st.tensors() {
        let (shard, file) = if name.contains("vision_tower") {
            (&mut first, "a.safetensors")
        } else {
            (&mut second, "b.safetensors")
        };
        weight_map.insert(name.clone(), file.into());
        shard.push((name, view));
    }
    std::fs::write(
        dir.path().join("a.safetensors"),
        safetensors::serialize(first, None).unwrap(),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("b.safetensors"),
        safetensors::serialize(second, None).unwrap(),
    )
    .unwrap();
    let index = serde_json::json!({"metadata": {}, "weight_map": weight_map});
    std::fs::write(
        dir.path().join("model.safetensors.index.json"),
        index.to_string(),
    )
    .unwrap();

    let sharded =
        Pi05::load(dir.path(), Precision::F32, &Device::Cpu).expect("sharded checkpoint loads");
    assert_eq!(sharded.config().expert.depth, 2);

    std::fs::remove_file(dir.path().join("a.safetensors")).unwrap();
    let message = load_error(dir.path());
    assert!(message.contains("a.safetensors"), "{message}");
}

#[test]
fn a_checkpoint_with_neither_embedding_name_says_both() {
    let (_tmp, dir) = edited_checkpoint(|name, d, s, b| {
        (!name.ends_with("embed_tokens.weight") && !name.ends_with("lm_head.weight"))
            .then_some((d, s, b))
    });
    let message = Pi05::load(&dir, Precision::F32, &Device::Cpu)
        .err()
        .expect("no embedding must fail")
        .to_string();
    assert!(
        message.contains("embed_tokens.weight") && message.contains("lm_head.weight"),
        "{message}"
    );
    assert_eq!(message.lines().count(), 1, "{message}");
}

/// A shard index entry must name a file beside the index: `""` and `"."` (the directory itself,
/// which used to surface as "No such device (os error 19)") and paths leaving the checkpoint are
/// one-line errors naming the index and the entry, before anything is opened.
#[test]
fn shard_index_entries_outside_the_checkpoint_are_refused() {
    let source = fixture(SOURCE).join("checkpoint");
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    std::fs::create_dir(&ckpt).unwrap();
    std::fs::copy(source.join("config.json"), ckpt.join("config.json")).unwrap();
    // the whole checkpoint as one shard outside the directory: only the path check refuses it
    let outside = dir.path().join("outside.safetensors");
    std::fs::copy(source.join("model.safetensors"), &outside).unwrap();
    let absolute = outside.display().to_string();
    for bad in [
        "",
        ".",
        "..",
        "../outside.safetensors",
        "./../outside.safetensors",
        absolute.as_str(),
        "..\\outside.safetensors",
    ] {
        let index = serde_json::json!({"weight_map": {Q_PROJ: bad}});
        std::fs::write(ckpt.join("model.safetensors.index.json"), index.to_string()).unwrap();
        let message = load_error(&ckpt);
        assert!(
            message.contains("model.safetensors.index.json")
                && message.contains(Q_PROJ)
                && message.contains("must name a shard file in the checkpoint directory"),
            "{bad:?}: {message}"
        );
        assert!(!message.contains('\n'), "{bad:?}: {message}");
    }
}
