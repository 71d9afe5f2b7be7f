//! The architecture descriptions under models/ agree with the variant tables.

use std::path::PathBuf;

use vla_backbone::{GemmaConfig, SiglipConfig};
use vla_pi05::config::{ModelConfig, PALIGEMMA_VOCAB_SIZE};

#[test]
fn pi05_description_matches_the_published_variants() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/pi05.json");
    let described = ModelConfig::from_file(&path).expect("models/pi05.json parses");
    // The same file without its "architecture" object falls back to the variant tables.
    let text = std::fs::read_to_string(&path).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json.as_object_mut().unwrap().remove("architecture");
    let from_variants = ModelConfig::from_json(&json.to_string(), &path).unwrap();
    assert_eq!(described, from_variants);
    assert_eq!(described.vlm, GemmaConfig::gemma_2b());
    assert_eq!(described.expert, GemmaConfig::gemma_300m());
    assert_eq!(described.vision, SiglipConfig::so400m_patch14_224());
    assert_eq!(described.vocab_size, PALIGEMMA_VOCAB_SIZE);
    assert_eq!(described.image_tokens(), 256);
}
