//! The checkpoint's `config.json` (lerobot's `PI05Config`), resolved to concrete model sizes.
//!
//! Sizes come from the variant tables (`gemma_2b`, `gemma_300m`, So400m/14) unless the file
//! carries an `"architecture"` object, which overrides them with this exact schema:
//! `{"vlm": {width, depth, mlp_dim, num_heads, num_kv_heads, head_dim, vocab_size},
//!   "expert": {width, depth, mlp_dim, num_heads, num_kv_heads, head_dim},
//!   "vision": {hidden_size, intermediate_size, num_hidden_layers, num_attention_heads,
//!              patch_size, image_size}}`.
//! A block given there makes its variant name irrelevant (it is not looked up).
//!
//! Two producers write this file ([`Producer`]): lerobot serialises its whole `PI05Config`
//! (with `"type": "pi05"`); openpi's `examples/convert_jax_model_to_pytorch.py` writes only
//! `{action_dim, action_horizon, paligemma_variant, action_expert_variant, precision}`, and
//! its model then has openpi's three camera slots ([`OPENPI_CAMERAS`]).

use std::path::Path;

use indexmap::IndexMap;
use serde::Deserialize;
use serde_json::Value;
use vla_backbone::{GemmaConfig, SiglipConfig};

use vla_core::features::{camera_features, CameraFeature, Feature};
use vla_core::CheckpointError;

/// PaliGemma's vocabulary (lerobot hard-codes it).
pub const PALIGEMMA_VOCAB_SIZE: usize = 257_152;

/// openpi's image slots (`openpi.models.model.IMAGE_KEYS`), in the order its model embeds them.
pub const OPENPI_CAMERAS: [&str; 3] = ["base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb"];

/// Who wrote the checkpoint: it decides what the config's silence means and how frames are
/// resized.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Producer {
    /// lerobot's `PI05Policy.save_pretrained` (any version): frames resized inside the model
    /// (`resize_with_pad_torch`, float bilinear without antialias).
    Lerobot,
    /// openpi's PyTorch conversion: frames resized as openpi_client does (PIL bilinear,
    /// uint8), before the server sees them.
    Openpi,
}

/// The lerobot policy type a `config.json` must name, and the defaults that differ with it:
/// lerobot 0.6.1's `PI0Config` and `PI05Config` are the same dataclass (the same fields, the
/// same defaults) but for the type name and `tokenizer_max_length` (48 and 200), so one
/// schema reads both.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PolicyType {
    /// lerobot's `"type"`: `"pi05"`, `"pi0"`.
    pub name: &'static str,
    /// `tokenizer_max_length` when the file leaves it out.
    pub tokenizer_max_length: usize,
    /// The expert's norms are adaRMS conditioned on the time (π0.5), not plain (π0); lerobot's
    /// `use_adarms` of the expert.
    pub adaptive_expert: bool,
}

/// π0.5 (`PI05Config`).
pub const PI05_TYPE: PolicyType = PolicyType {
    name: "pi05",
    tokenizer_max_length: 200,
    adaptive_expert: true,
};

#[derive(Debug, Clone, PartialEq)]
pub struct ModelConfig {
    pub vision: SiglipConfig,
    pub vlm: GemmaConfig,
    pub vocab_size: usize,
    pub expert: GemmaConfig,
    pub chunk_size: usize,
    pub max_action_dim: usize,
    pub max_state_dim: usize,
    pub num_inference_steps: usize,
    pub tokenizer_max_length: usize,
    pub min_period: f64,
    pub max_period: f64,
    pub cameras: Vec<CameraFeature>,
    /// `input_features["observation.state"].shape[0]`, when the checkpoint declares it.
    pub state_dim: Option<usize>,
    /// `output_features["action"].shape[0]`: the robot's action dimension.
    pub action_dim: Option<usize>,
    pub producer: Producer,
    /// lerobot ≥ 0.5.1 `use_relative_actions`: the model predicts actions relative to the
    /// state (the processor files say on which joints).
    pub relative_actions: bool,
}

#[derive(Deserialize)]
struct RawConfig {
    #[serde(rename = "type")]
    kind: Option<String>,
    paligemma_variant: Option<String>,
    action_expert_variant: Option<String>,
    chunk_size: Option<usize>,
    max_action_dim: Option<usize>,
    max_state_dim: Option<usize>,
    num_inference_steps: Option<usize>,
    image_resolution: Option<Vec<usize>>,
    tokenizer_max_length: Option<usize>,
    min_period: Option<f64>,
    max_period: Option<f64>,
    /// In file order: lerobot feeds the cameras to the model in this order.
    input_features: Option<IndexMap<String, Feature>>,
    output_features: Option<IndexMap<String, Feature>>,
    architecture: Option<Architecture>,
    /// openpi's name for `chunk_size`.
    action_horizon: Option<usize>,
    /// openpi's name for `max_action_dim` (the model's padded width, 32).
    action_dim: Option<usize>,
    use_relative_actions: Option<bool>,
}

/// The `"architecture"` object: the backbone's own config types, so the schema is theirs.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct Architecture {
    vlm: Option<VlmArchitecture>,
    expert: Option<GemmaConfig>,
    vision: Option<SiglipConfig>,
}

/// `architecture.vlm`: the language model's decoder plus its vocabulary.
#[derive(Deserialize)]
#[serde(try_from = "serde_json::Map<String, Value>")]
struct VlmArchitecture {
    decoder: GemmaConfig,
    vocab_size: Option<usize>,
}

impl TryFrom<serde_json::Map<String, Value>> for VlmArchitecture {
    type Error = String;

    fn try_from(mut map: serde_json::Map<String, Value>) -> Result<Self, String> {
        let vocab_size = match map.remove("vocab_size") {
            None => None,
            Some(v) => Some(serde_json::from_value(v).map_err(|e| format!("vocab_size: {e}"))?),
        };
        let decoder = serde_path_to_error::deserialize(Value::Object(map)).map_err(|e| {
            let at = e.path().to_string();
            format!("{at}: {}", e.into_inner())
        })?;
        Ok(Self {
            decoder,
            vocab_size,
        })
    }
}

/// openpi's `gemma.get_config` sizes. The `_lora` variants are the same model with adapters,
/// which openpi's converter merges into the saved weights.
fn gemma_variant(
    path: &Path,
    field: &'static str,
    name: &str,
) -> Result<GemmaConfig, CheckpointError> {
    match name {
        "gemma_2b" | "gemma_2b_lora" => Ok(GemmaConfig::gemma_2b()),
        "gemma_300m" | "gemma_300m_lora" => Ok(GemmaConfig::gemma_300m()),
        _ => Err(CheckpointError::UnknownVariant {
            path: path.to_path_buf(),
            field,
            variant: name.to_string(),
            known: "gemma_2b, gemma_300m, gemma_2b_lora, gemma_300m_lora, or an \"architecture\" object giving the sizes",
        }),
    }
}

/// The largest size any config entry may give. Gemma's vocabulary, 257 152, is the largest in
/// a π0.5 checkpoint; with every size at most 2^20 no product of the few sizes a tensor shape
/// is made of overflows (fuzzing a debug build: `"num_heads": 18446744073709551615` panicked
/// computing heads × head_dim).
pub const MAX_CONFIG_SIZE: usize = 1 << 20;

impl ModelConfig {
    /// A π0.5 `config.json`.
    pub fn from_file(path: &Path) -> Result<Self, CheckpointError> {
        Self::from_file_as(path, &PI05_TYPE)
    }

    /// A `config.json` that must be of `policy`'s type.
    pub fn from_file_as(path: &Path, policy: &PolicyType) -> Result<Self, CheckpointError> {
        let text = std::fs::read_to_string(path).map_err(|source| {
            let dir = path.parent().unwrap_or(Path::new("."));
            if source.kind() != std::io::ErrorKind::NotFound {
                CheckpointError::Io {
                    path: path.to_path_buf(),
                    source,
                }
            } else if dir.join("adapter_config.json").is_file() {
                CheckpointError::PeftAdapter {
                    dir: dir.to_path_buf(),
                }
            } else {
                CheckpointError::NoConfig {
                    path: path.to_path_buf(),
                }
            }
        })?;
        Self::from_json_as(&text, path, policy)
    }

    /// A π0.5 config's text; `path` is only used to name the file in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, CheckpointError> {
        Self::from_json_as(text, path, &PI05_TYPE)
    }

    /// A config's text that must be of `policy`'s type; `path` names the file in errors.
    pub fn from_json_as(
        text: &str,
        path: &Path,
        policy: &PolicyType,
    ) -> Result<Self, CheckpointError> {
        let bad = |reason: String| CheckpointError::BadConfig {
            path: path.to_path_buf(),
            reason,
        };
        let de = &mut serde_json::Deserializer::from_str(text);
        let raw: RawConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let at = e.path().to_string();
            let error = e.into_inner();
            if at == "." {
                bad(error.to_string())
            } else {
                bad(format!("{at}: {error}"))
            }
        })?;
        if let Some(kind) = &raw.kind {
            if kind != policy.name {
                return Err(bad(format!(
                    "policy type is `{kind}`, this loader runs `{}`",
                    policy.name
                )));
            }
        }
        // lerobot always writes its `type`; openpi's converter writes `action_horizon` instead.
        let producer = if raw.kind.is_none() && raw.action_horizon.is_some() {
            Producer::Openpi
        } else {
            Producer::Lerobot
        };
        let arch = raw.architecture.unwrap_or_default();
        let (vlm, vocab_size) = match arch.vlm {
            Some(given) => (
                given.decoder,
                given.vocab_size.unwrap_or(PALIGEMMA_VOCAB_SIZE),
            ),
            None => (
                gemma_variant(
                    path,
                    "paligemma_variant",
                    raw.paligemma_variant.as_deref().unwrap_or("gemma_2b"),
                )?,
                PALIGEMMA_VOCAB_SIZE,
            ),
        };
        let expert = match arch.expert {
            Some(given) => given,
            None => gemma_variant(
                path,
                "action_expert_variant",
                raw.action_expert_variant.as_deref().unwrap_or("gemma_300m"),
            )?,
        };
        let mut vision = arch.vision.unwrap_or_else(SiglipConfig::so400m_patch14_224);
        if let Some(resolution) = &raw.image_resolution {
            match resolution.as_slice() {
                [h, w] if h == w => vision.image_size = *h,
                _ => {
                    return Err(bad(format!(
                        "image_resolution {resolution:?} must be square [S, S]"
                    )))
                }
            }
        }
        let mut cameras = raw
            .input_features
            .as_ref()
            .map(camera_features)
            .unwrap_or_default();
        if cameras.is_empty() && producer == Producer::Openpi {
            let s = vision.image_size;
            cameras = OPENPI_CAMERAS
                .iter()
                .map(|name| CameraFeature {
                    name: name.to_string(),
                    shape: vec![3, s, s],
                })
                .collect();
        }
        let first_dim = |features: &Option<IndexMap<String, Feature>>, name: &str| {
            features
                .as_ref()
                .and_then(|f| f.get(name))
                .and_then(|f| f.shape.first().copied())
        };
        let state_dim = first_dim(&raw.input_features, "observation.state");
        let action_dim = first_dim(&raw.output_features, "action");

        let cfg = Self {
            vision,
            vlm,
            vocab_size,
            expert,
            chunk_size: raw.chunk_size.or(raw.action_horizon).unwrap_or(50),
            max_action_dim: raw.max_action_dim.or(raw.action_dim).unwrap_or(32),
            max_state_dim: raw.max_state_dim.unwrap_or(32),
            num_inference_steps: raw.num_inference_steps.unwrap_or(10),
            tokenizer_max_length: raw
                .tokenizer_max_length
                .unwrap_or(policy.tokenizer_max_length),
            min_period: raw.min_period.unwrap_or(4e-3),
            max_period: raw.max_period.unwrap_or(4.0),
            cameras,
            state_dim,
            action_dim,
            producer,
            relative_actions: raw.use_relative_actions.unwrap_or(false),
        };
        cfg.validate().map_err(bad)?;
        Ok(cfg)
    }

    /// Checks the sizes that must agree for the model to be computable at all, so that a bad
    /// file fails here with a sentence rather than deep inside a matmul.
    fn validate(&self) -> Result<(), String> {
        let (v, e, vis) = (&self.vlm, &self.expert, &self.vision);
        let sizes = [
            ("vlm.width", v.width),
            ("vlm.depth", v.depth),
            ("vlm.mlp_dim", v.mlp_dim),
            ("vlm.num_heads", v.num_heads),
            ("vlm.num_kv_heads", v.num_kv_heads),
            ("vlm.head_dim", v.head_dim),
            ("expert.width", e.width),
            ("expert.depth", e.depth),
            ("expert.mlp_dim", e.mlp_dim),
            ("expert.num_heads", e.num_heads),
            ("expert.num_kv_heads", e.num_kv_heads),
            ("expert.head_dim", e.head_dim),
            ("vision.hidden_size", vis.hidden_size),
            ("vision.intermediate_size", vis.intermediate_size),
            ("vision.num_hidden_layers", vis.num_hidden_layers),
            ("vision.num_attention_heads", vis.num_attention_heads),
            ("vision.patch_size", vis.patch_size),
            ("vision.image_size", vis.image_size),
            ("chunk_size", self.chunk_size),
            ("max_action_dim", self.max_action_dim),
            ("max_state_dim", self.max_state_dim),
            ("num_inference_steps", self.num_inference_steps),
            ("tokenizer_max_length", self.tokenizer_max_length),
            ("vocab_size", self.vocab_size),
        ];
        if let Some((name, n)) = sizes.iter().find(|(_, n)| *n > MAX_CONFIG_SIZE) {
            return Err(format!(
                "{name} is {n}, above {MAX_CONFIG_SIZE}, the largest size this engine accepts"
            ));
        }
        let positive = [
            ("vlm.width", v.width),
            ("vlm.depth", v.depth),
            ("vlm.num_heads", v.num_heads),
            ("vlm.num_kv_heads", v.num_kv_heads),
            ("vlm.head_dim", v.head_dim),
            ("expert.width", e.width),
            ("expert.num_heads", e.num_heads),
            ("expert.num_kv_heads", e.num_kv_heads),
            ("vision.patch_size", self.vision.patch_size),
            (
                "vision.num_attention_heads",
                self.vision.num_attention_heads,
            ),
            ("chunk_size", self.chunk_size),
            ("max_action_dim", self.max_action_dim),
            ("num_inference_steps", self.num_inference_steps),
            ("vocab_size", self.vocab_size),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, n)| *n == 0) {
            return Err(format!("{name} must be positive"));
        }
        if v.depth != e.depth {
            return Err(format!("expert depth {} must equal vlm depth {} (one expert layer reads each prefix layer)", e.depth, v.depth));
        }
        if v.num_kv_heads != e.num_kv_heads || v.head_dim != e.head_dim {
            return Err("expert and vlm must share num_kv_heads and head_dim (the expert reads the prefix cache)".into());
        }
        if v.num_heads % v.num_kv_heads != 0 || e.num_heads % e.num_kv_heads != 0 {
            return Err("num_heads must be a multiple of num_kv_heads".into());
        }
        if v.head_dim % 2 != 0 {
            return Err("head_dim must be even (rotary embedding)".into());
        }
        if e.width % 2 != 0 {
            return Err("expert width must be even (sine-cosine time embedding)".into());
        }
        let vis = &self.vision;
        if !vis.image_size.is_multiple_of(vis.patch_size)
            || !vis.hidden_size.is_multiple_of(vis.num_attention_heads)
        {
            return Err("vision image_size must be a multiple of patch_size, hidden_size of num_attention_heads".into());
        }
        Ok(())
    }

    pub fn image_tokens(&self) -> usize {
        self.vision.num_patches()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error_of(json: &str) -> String {
        ModelConfig::from_json(json, Path::new("ckpt/config.json"))
            .unwrap_err()
            .to_string()
    }

    const VLM: &str = r#""width": 64, "depth": 2, "mlp_dim": 128, "num_heads": 2, "num_kv_heads": 1, "head_dim": 32"#;

    #[test]
    fn architecture_errors_name_the_entry() {
        let typo = format!(r#"{{"architecture": {{"vlm": {{{VLM}, "widht": 3}}}}}}"#);
        let e = error_of(&typo);
        assert!(
            e.contains("ckpt/config.json") && e.contains("architecture.vlm") && e.contains("widht"),
            "{e}"
        );
        let wrong_type = r#"{"architecture": {"expert": {"width": "wide"}}}"#;
        let e = error_of(wrong_type);
        assert!(e.contains("architecture.expert.width"), "{e}");
        let unknown_block = r#"{"architecture": {"vision_tower": {}}}"#;
        assert!(error_of(unknown_block).contains("vision_tower"));
        let bad_feature =
            r#"{"input_features": {"observation.state": {"type": "STATE", "shape": [-1]}}}"#;
        assert!(error_of(bad_feature).contains("input_features.observation.state.shape"));
    }

    #[test]
    fn sizes_too_large_to_multiply_are_refused() {
        let huge = format!(
            r#"{{"architecture": {{"vlm": {{{}}}}}}}"#,
            VLM.replace(r#""num_heads": 2"#, r#""num_heads": 18446744073709551615"#)
        );
        let e = error_of(&huge);
        assert!(
            e.contains("vlm.num_heads is 18446744073709551615, above 1048576"),
            "{e}"
        );
        let e = error_of(r#"{"image_resolution": [4294967296, 4294967296]}"#);
        assert!(e.contains("vision.image_size is 4294967296"), "{e}");
    }

    #[test]
    fn architecture_sizes_replace_the_variant_tables() {
        let json = format!(
            r#"{{"architecture": {{"vlm": {{{VLM}, "vocab_size": 300}}, "expert": {{{VLM}}}}}}}"#
        );
        let cfg = ModelConfig::from_json(&json, Path::new("config.json")).unwrap();
        assert_eq!((cfg.vlm.width, cfg.vlm.depth, cfg.vocab_size), (64, 2, 300));
        assert_eq!(cfg.vlm.rms_norm_eps, GemmaConfig::gemma_2b().rms_norm_eps);
        assert_eq!(cfg.expert.mlp_dim, 128);
        assert_eq!(cfg.vision, SiglipConfig::so400m_patch14_224());
    }

    /// What openpi's examples/convert_jax_model_to_pytorch.py writes for pi05_libero.
    #[test]
    fn openpi_conversion_config_means_openpi_defaults() {
        let json = r#"{"action_dim": 32, "action_horizon": 10, "paligemma_variant": "gemma_2b_lora", "action_expert_variant": "gemma_300m", "precision": "bfloat16"}"#;
        let cfg = ModelConfig::from_json(json, Path::new("config.json")).unwrap();
        assert_eq!(cfg.producer, Producer::Openpi);
        assert_eq!((cfg.chunk_size, cfg.max_action_dim), (10, 32));
        assert_eq!(cfg.vlm, GemmaConfig::gemma_2b());
        let names: Vec<&str> = cfg.cameras.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, OPENPI_CAMERAS);
        assert!(cfg.cameras.iter().all(|c| c.shape == [3, 224, 224]));
        // lerobot's own serialisation keeps its chunk size and has no default cameras.
        let lerobot = r#"{"type": "pi05", "chunk_size": 50, "action_horizon": 10}"#;
        let cfg = ModelConfig::from_json(lerobot, Path::new("config.json")).unwrap();
        assert_eq!((cfg.producer, cfg.chunk_size), (Producer::Lerobot, 50));
        assert!(cfg.cameras.is_empty());
    }

    #[test]
    fn architecture_blocks_make_variant_names_irrelevant() {
        let json = format!(
            r#"{{"paligemma_variant": "tiny_vlm", "action_expert_variant": "tiny_expert", "architecture": {{"vlm": {{{VLM}}}, "expert": {{{VLM}}}}}}}"#
        );
        let cfg = ModelConfig::from_json(&json, Path::new("config.json")).unwrap();
        assert_eq!((cfg.vlm.width, cfg.expert.width), (64, 64));
        // Without the block the name still has to be one openpi knows.
        let e = error_of(r#"{"paligemma_variant": "tiny_vlm"}"#);
        assert!(e.contains("tiny_vlm") && e.contains("gemma_2b_lora"), "{e}");
    }

    #[test]
    fn missing_config_says_what_to_write_and_peft_adapters_say_merge() {
        let dir = std::env::temp_dir().join(format!("vla-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = ModelConfig::from_file(&dir.join("config.json"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("action_horizon") && e.contains("train_pytorch"),
            "{e}"
        );
        std::fs::write(dir.join("adapter_config.json"), "{}").unwrap();
        let e = ModelConfig::from_file(&dir.join("config.json"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("PEFT adapter") && e.contains("merge_and_unload"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
