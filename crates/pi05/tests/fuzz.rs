//! Fuzzing the checkpoint loader's parsers: `config.json` (with its "architecture" object),
//! the safetensors headers it maps and the shard index. Seeded mutations of the tiny fixture,
//! each case under `catch_unwind` and the allocation guard (see `tests/fuzz/harness.rs`):
//! a bad file must be a `CheckpointError` with a message, never a panic or a huge allocation.

#[path = "fuzz/entry.rs"]
mod entry;
#[path = "../../../tests/fuzz/harness.rs"]
mod harness;

use std::path::{Path, PathBuf};

use harness::{cases, corpus, mutate, mutate_safetensors, run_cases, Rng};
use safetensors::tensor::TensorView;
use safetensors::SafeTensors;

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_f32_1cam/checkpoint")
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// JSON-aware edits on top of the byte mutations: sizes and values of the config replaced by
/// huge, zero, negative, fractional and NaN-like spellings.
fn mutate_json(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut data = mutate(rng, seeds, |_| 0);
    if rng.chance(1, 2) {
        for _ in 0..1 + rng.below(3) {
            harness::replace_number(rng, &mut data, 0);
        }
    }
    data
}

const CONFIG_REGRESSIONS: &[(&str, &str)] = &[
    (
        "zero kv heads",
        r#"{"architecture": {"vlm": {"width": 64, "depth": 2, "mlp_dim": 128, "num_heads": 4, "num_kv_heads": 0, "head_dim": 16}}}"#,
    ),
    (
        "huge sizes",
        r#"{"architecture": {"vlm": {"width": 1000000000000, "depth": 1000000000000, "mlp_dim": 1000000000000, "num_heads": 1000000000000, "num_kv_heads": 1, "head_dim": 2, "vocab_size": 18446744073709551615}, "expert": {"width": 2, "depth": 1000000000000, "mlp_dim": 1, "num_heads": 1, "num_kv_heads": 1, "head_dim": 2}}}"#,
    ),
    (
        "vision zero patch",
        r#"{"architecture": {"vision": {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 2, "num_attention_heads": 2, "patch_size": 0, "image_size": 28}}}"#,
    ),
    (
        "vision huge image",
        r#"{"image_resolution": [18446744073709551615, 18446744073709551615]}"#,
    ),
    (
        "negative feature shape",
        r#"{"input_features": {"observation.state": {"type": "STATE", "shape": [-1]}}}"#,
    ),
    ("not an object", "[1, 2, 3]"),
    // cargo fuzz (model_config): a JSON key holding an escaped newline went into the message
    // raw, so the error took two lines; a variant name likewise.
    ("key holding a newline", r#"{"typ\n_obs_steps": c}"#),
    (
        "variant holding a newline",
        r#"{"paligemma_variant": "gemma\n2b"}"#,
    ),
    ("nan period", r#"{"min_period": NaN}"#),
];

#[test]
fn fuzz_config_json() {
    let seeds = vec![read(&fixture_dir().join("config.json"))];
    let regressions: Vec<(&str, Vec<u8>)> = CONFIG_REGRESSIONS
        .iter()
        .map(|(n, t)| (*n, t.as_bytes().to_vec()))
        .collect();
    let seed = 0x5eed_c0f1;
    let inputs = corpus(seed, cases(20000), &seeds, &regressions, |rng| {
        mutate_json(rng, &seeds)
    });
    run_cases("policy/config.json", seed, inputs, |bytes| {
        entry::config_json(bytes).into()
    });
}

/// A temp checkpoint with the fixture's config and `weights` as `model.safetensors`.
struct TempCheckpoint {
    _dir: tempfile::TempDir,
    path: PathBuf,
}

impl TempCheckpoint {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().to_path_buf();
        std::fs::copy(fixture_dir().join("config.json"), path.join("config.json")).unwrap();
        Self { _dir: dir, path }
    }
}

/// A valid safetensors file of the fixture's first `n` tensors (by name), for short seeds.
fn subset(bytes: &[u8], keep: impl Fn(&str) -> bool) -> Vec<u8> {
    let st = SafeTensors::deserialize(bytes).unwrap();
    let mut views: Vec<(String, TensorView)> =
        st.tensors().into_iter().filter(|(n, _)| keep(n)).collect();
    views.sort_by(|a, b| a.0.cmp(&b.0));
    safetensors::serialize(views, None).unwrap()
}

#[test]
fn fuzz_checkpoint_safetensors() {
    let weights = read(&fixture_dir().join("model.safetensors"));
    let small = subset(&weights, |n| n.contains("multi_modal_projector"));
    let seeds = vec![weights.clone(), small];
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("empty file", Vec::new()),
        ("length only", 1_000_000_000_000u64.to_le_bytes().to_vec()),
        ("header length u64::MAX", {
            let mut w = weights.clone();
            w[..8].copy_from_slice(&u64::MAX.to_le_bytes());
            w
        }),
        ("shape claims 10^12 elements", {
            let mut h = b"{\"model.paligemma_with_expert.x\":{\"dtype\":\"F32\",\"shape\":[1000000,1000000],\"data_offsets\":[0,4]}}".to_vec();
            let mut out = (h.len() as u64).to_le_bytes().to_vec();
            out.append(&mut h);
            out.extend_from_slice(&[0; 4]);
            out
        }),
    ];
    let tmp = TempCheckpoint::new();
    let target = tmp.path.join("model.safetensors");
    let seed = 0x5eed_5afe;
    let inputs = corpus(seed, cases(2000), &seeds, &regressions, |rng| {
        mutate_safetensors(rng, &seeds)
    });
    run_cases("policy/model.safetensors", seed, inputs, |bytes| {
        std::fs::write(&target, bytes).unwrap();
        entry::load(&tmp.path).into()
    });
}

/// The fixture split into two shards plus `model.safetensors.index.json`.
fn sharded(dir: &Path) -> Vec<u8> {
    let weights = read(&fixture_dir().join("model.safetensors"));
    let st = SafeTensors::deserialize(&weights).unwrap();
    let mut names: Vec<String> = st.names().into_iter().map(String::from).collect();
    names.sort();
    let half = names.len() / 2;
    let mut map = serde_json::Map::new();
    for (i, part) in [&names[..half], &names[half..]].iter().enumerate() {
        let file = format!("model-0000{}-of-00002.safetensors", i + 1);
        let shard = subset(&weights, |n| part.iter().any(|p| p == n));
        std::fs::write(dir.join(&file), shard).unwrap();
        for n in part.iter() {
            map.insert(n.clone(), serde_json::Value::String(file.clone()));
        }
    }
    let index = serde_json::json!({"metadata": {"total_size": weights.len()}, "weight_map": map});
    serde_json::to_vec_pretty(&index).unwrap()
}

#[test]
fn fuzz_shard_index() {
    let tmp = TempCheckpoint::new();
    let index = sharded(&tmp.path);
    let seeds = vec![index.clone()];
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        (
            "weight_map not an object",
            br#"{"weight_map": [1, 2]}"#.to_vec(),
        ),
        (
            "entry not a string",
            br#"{"weight_map": {"a": 3}}"#.to_vec(),
        ),
        (
            "parent directory",
            br#"{"weight_map": {"a": ".."}}"#.to_vec(),
        ),
        (
            "absolute path",
            br#"{"weight_map": {"a": "/etc/passwd"}}"#.to_vec(),
        ),
        ("empty file name", br#"{"weight_map": {"a": ""}}"#.to_vec()),
        (
            "the directory itself",
            br#"{"weight_map": {"a": "."}}"#.to_vec(),
        ),
        ("empty map", br#"{"weight_map": {}}"#.to_vec()),
    ];
    let target = tmp.path.join("model.safetensors.index.json");
    let seed = 0x5eed_1dec;
    let inputs = corpus(seed, cases(1500), &seeds, &regressions, |rng| {
        let mut data = mutate(rng, &seeds, |_| 0);
        // Point entries at each other's shard, a missing one, or a file that is not one.
        if rng.chance(1, 3) {
            let text = String::from_utf8_lossy(&data).into_owned();
            let with = *rng.pick(&[
                "model-00003-of-00002.safetensors",
                "config.json",
                "model.safetensors.index.json",
                "model-00001-of-00002.safetensors",
                "",
                ".",
            ]);
            let from = *rng.pick(&[
                "model-00001-of-00002.safetensors",
                "model-00002-of-00002.safetensors",
            ]);
            data = text.replacen(from, with, 1 + rng.below(3)).into_bytes();
        }
        data
    });
    run_cases(
        "policy/model.safetensors.index.json",
        seed,
        inputs,
        |bytes| {
            std::fs::write(&target, bytes).unwrap();
            entry::load(&tmp.path).into()
        },
    );
}

#[test]
fn fuzz_checkpoint_config() {
    let tmp = TempCheckpoint::new();
    std::fs::copy(
        fixture_dir().join("model.safetensors"),
        tmp.path.join("model.safetensors"),
    )
    .unwrap();
    let seeds = vec![read(&fixture_dir().join("config.json"))];
    let target = tmp.path.join("config.json");
    // A debug build (overflow checks) of this test, ten times the cases, found a config whose
    // head count made heads x head_dim overflow while the model was built.
    let regressions: Vec<(&str, Vec<u8>)> = vec![("num_heads 2^64-1", {
        let t = String::from_utf8(seeds[0].clone()).unwrap();
        let at = t.find("\"num_heads\": ").expect("fixture has num_heads");
        let end = at + t[at..].find(',').unwrap();
        format!(
            "{}\"num_heads\": 18446744073709551615{}",
            &t[..at],
            &t[end..]
        )
        .into_bytes()
    })];
    let seed = 0x5eed_c0ad;
    let inputs = corpus(seed, cases(1000), &seeds, &regressions, |rng| {
        mutate_json(rng, &seeds)
    });
    run_cases("policy/config.json+load", seed, inputs, |bytes| {
        std::fs::write(&target, bytes).unwrap();
        entry::load(&tmp.path).into()
    });
}
