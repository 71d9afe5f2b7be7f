//! Cameras take their slots in the order lerobot gives them to the model: `input_features` as
//! config.json lists them, not sorted. The fixture's config.json was written by lerobot's own
//! `PI05Config._save_pretrained` with ALOHA-style names, and `image_features.json` is the order
//! lerobot uses after reloading it (tools/reference/make_camera_order_fixture.py).

use std::path::PathBuf;

use vla_pi05::ModelConfig;

#[test]
fn cameras_keep_the_order_lerobot_uses() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/camera_order");
    let config = ModelConfig::from_file(&dir.join("config.json")).expect("lerobot's config loads");
    let text = std::fs::read_to_string(dir.join("image_features.json")).unwrap();
    let lerobot_order: Vec<String> = serde_json::from_str(&text).unwrap();
    let ours: Vec<&str> = config.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(ours, lerobot_order);
    assert_eq!(config.state_dim, Some(14));
    assert_eq!(config.action_dim, Some(14));
}
