//! π0's `config.json` is lerobot's serialised `PI0Config`: the same dataclass as `PI05Config`
//! (every field, every default) but for its `"type": "pi0"` and `tokenizer_max_length` 48
//! (π0's prompt holds the task alone; π0.5's the state too). It is read by π0.5's schema
//! ([`vla_pi05::ModelConfig`], with its `"architecture"` override) under [`PI0_TYPE`].

use std::path::Path;

use vla_core::weights::NameScheme;
use vla_core::CheckpointError;
use vla_pi05::{ModelConfig, PolicyType};

/// lerobot's `PI0Config`.
pub const PI0_TYPE: PolicyType = PolicyType {
    name: "pi0",
    tokenizer_max_length: 48,
    adaptive_expert: false,
};

/// π0's tensor names are π0.5's (`model.` in front when lerobot wrote the file).
pub const PI0_NAMES: NameScheme = NameScheme {
    model: "π0",
    root: "paligemma_with_expert.",
    prefixes: &["model.", ""],
};

/// Whether a parsed `config.json` is a π0 checkpoint's: lerobot always writes its `type`.
pub fn is_pi0(config: &serde_json::Value) -> bool {
    config.get("type").and_then(|t| t.as_str()) == Some(PI0_TYPE.name)
}

/// `dir/config.json` as a π0 config.
pub fn read(dir: &Path) -> Result<ModelConfig, CheckpointError> {
    ModelConfig::from_file_as(&dir.join("config.json"), &PI0_TYPE)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARCH: &str = r#""architecture": {"vlm": {"width": 32, "depth": 2, "mlp_dim": 64, "num_heads": 2, "num_kv_heads": 1, "head_dim": 16}, "expert": {"width": 32, "depth": 2, "mlp_dim": 64, "num_heads": 2, "num_kv_heads": 1, "head_dim": 16}}"#;

    fn parse(json: &str) -> Result<ModelConfig, CheckpointError> {
        ModelConfig::from_json_as(json, Path::new("ckpt/config.json"), &PI0_TYPE)
    }

    #[test]
    fn pi0_defaults_are_pi0configs() {
        let cfg = parse(&format!(r#"{{"type": "pi0", {ARCH}}}"#)).unwrap();
        assert_eq!(cfg.tokenizer_max_length, 48);
        assert_eq!(
            (cfg.max_state_dim, cfg.max_action_dim, cfg.chunk_size),
            (32, 32, 50)
        );
        assert_eq!(cfg.num_inference_steps, 10);
        let cfg = parse(&format!(
            r#"{{"type": "pi0", "tokenizer_max_length": 20, "max_state_dim": 12, {ARCH}}}"#
        ))
        .unwrap();
        assert_eq!((cfg.tokenizer_max_length, cfg.max_state_dim), (20, 12));
    }

    #[test]
    fn another_policy_type_is_refused_by_name() {
        let e = parse(r#"{"type": "pi05"}"#).unwrap_err().to_string();
        assert!(
            e.contains("ckpt/config.json") && e.contains("`pi05`") && e.contains("`pi0`"),
            "{e}"
        );
    }

    #[test]
    fn only_lerobot_pi0_type_is_claimed() {
        let claims = |json: &str| is_pi0(&serde_json::from_str(json).unwrap());
        assert!(claims(r#"{"type": "pi0"}"#));
        assert!(!claims(r#"{"type": "pi05"}"#));
        assert!(!claims(r#"{"action_horizon": 10}"#));
        assert!(!claims(r#"{"type": 0}"#));
    }
}
