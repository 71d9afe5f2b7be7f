//! The checkpoint's `config.json` (lerobot's `PI05Config`), resolved to concrete model sizes.
//!
//! Sizes come from the variant tables (`gemma_2b`, `gemma_300m`, So400m/14) unless the file
//! carries an `"architecture"` object, which overrides them with this exact schema:
//! `{"vlm": {width, depth, mlp_dim, num_heads, num_kv_heads, head_dim, vocab_size},
//!   "expert": {width, depth, mlp_dim, num_heads, num_kv_heads, head_dim},
//!   "vision": {hidden_size, intermediate_size, num_hidden_layers, num_attention_heads,
//!              patch_size, image_size}}`.

use std::path::Path;

use serde::Deserialize;
use serde_json::Value;
use vla_backbone::{GemmaConfig, SiglipConfig};

use crate::error::CheckpointError;

/// PaliGemma's vocabulary (lerobot hard-codes it).
pub const PALIGEMMA_VOCAB_SIZE: usize = 257_152;

/// One camera input named in `input_features`, in the order the checkpoint lists them.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFeature {
    pub name: String,
    pub shape: Vec<usize>,
}

impl CameraFeature {
    /// The name after the last dot (`base_0_rgb` for `observation.images.base_0_rgb`).
    pub fn short_name(&self) -> &str {
        self.name.rsplit('.').next().unwrap_or(&self.name)
    }

    /// Whether a robot's `name` for a camera means this one: the feature name, its short
    /// name, or the feature name with `/` for `.` (openpi clients' nested keys).
    pub fn is_called(&self, name: &str) -> bool {
        self.name == name || self.short_name() == name || self.name.replace('.', "/") == name
    }
}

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
    input_features: Option<serde_json::Map<String, Value>>,
    output_features: Option<serde_json::Map<String, Value>>,
    architecture: Option<Architecture>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Architecture {
    vlm: Option<DecoderSizes>,
    expert: Option<DecoderSizes>,
    vision: Option<VisionSizes>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DecoderSizes {
    width: usize,
    depth: usize,
    mlp_dim: usize,
    num_heads: usize,
    num_kv_heads: usize,
    head_dim: usize,
    vocab_size: Option<usize>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct VisionSizes {
    hidden_size: usize,
    intermediate_size: usize,
    num_hidden_layers: usize,
    num_attention_heads: usize,
    patch_size: usize,
    image_size: usize,
}

fn gemma_variant(
    path: &Path,
    field: &'static str,
    name: &str,
) -> Result<GemmaConfig, CheckpointError> {
    match name {
        "gemma_2b" => Ok(GemmaConfig::gemma_2b()),
        "gemma_300m" => Ok(GemmaConfig::gemma_300m()),
        _ => Err(CheckpointError::UnknownVariant {
            path: path.to_path_buf(),
            field,
            variant: name.to_string(),
            known: "gemma_2b, gemma_300m",
        }),
    }
}

fn apply_sizes(base: &GemmaConfig, sizes: &DecoderSizes) -> GemmaConfig {
    GemmaConfig {
        width: sizes.width,
        depth: sizes.depth,
        mlp_dim: sizes.mlp_dim,
        num_heads: sizes.num_heads,
        num_kv_heads: sizes.num_kv_heads,
        head_dim: sizes.head_dim,
        ..base.clone()
    }
}

fn feature_shape(value: &Value) -> Option<Vec<usize>> {
    value
        .get("shape")?
        .as_array()?
        .iter()
        .map(|d| d.as_u64().map(|d| d as usize))
        .collect()
}

impl ModelConfig {
    pub fn from_file(path: &Path) -> Result<Self, CheckpointError> {
        let text = std::fs::read_to_string(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text, path)
    }

    /// `path` is only used to name the file in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, CheckpointError> {
        let bad = |reason: String| CheckpointError::BadConfig {
            path: path.to_path_buf(),
            reason,
        };
        let raw: RawConfig = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        if let Some(kind) = &raw.kind {
            if kind != "pi05" {
                return Err(bad(format!(
                    "policy type is `{kind}`, this engine runs `pi05`"
                )));
            }
        }
        let mut vlm = gemma_variant(
            path,
            "paligemma_variant",
            raw.paligemma_variant.as_deref().unwrap_or("gemma_2b"),
        )?;
        let mut expert = gemma_variant(
            path,
            "action_expert_variant",
            raw.action_expert_variant.as_deref().unwrap_or("gemma_300m"),
        )?;
        let mut vocab_size = PALIGEMMA_VOCAB_SIZE;
        let mut vision = SiglipConfig::so400m_patch14_224();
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
        if let Some(arch) = &raw.architecture {
            if let Some(sizes) = &arch.vlm {
                vlm = apply_sizes(&vlm, sizes);
                vocab_size = sizes.vocab_size.unwrap_or(vocab_size);
            }
            if let Some(sizes) = &arch.expert {
                expert = apply_sizes(&expert, sizes);
            }
            if let Some(v) = &arch.vision {
                vision = SiglipConfig {
                    hidden_size: v.hidden_size,
                    intermediate_size: v.intermediate_size,
                    num_hidden_layers: v.num_hidden_layers,
                    num_attention_heads: v.num_attention_heads,
                    patch_size: v.patch_size,
                    image_size: v.image_size,
                    layer_norm_eps: vision.layer_norm_eps,
                };
            }
        }
        let cameras = raw
            .input_features
            .iter()
            .flatten()
            .filter(|(_, v)| v.get("type").and_then(Value::as_str) == Some("VISUAL"))
            .map(|(name, v)| CameraFeature {
                name: name.clone(),
                shape: feature_shape(v).unwrap_or_default(),
            })
            .collect();
        let state_dim = raw
            .input_features
            .as_ref()
            .and_then(|f| f.get("observation.state"))
            .and_then(feature_shape)
            .and_then(|s| s.first().copied());
        let action_dim = raw
            .output_features
            .as_ref()
            .and_then(|f| f.get("action"))
            .and_then(feature_shape)
            .and_then(|s| s.first().copied());

        let cfg = Self {
            vision,
            vlm,
            vocab_size,
            expert,
            chunk_size: raw.chunk_size.unwrap_or(50),
            max_action_dim: raw.max_action_dim.unwrap_or(32),
            max_state_dim: raw.max_state_dim.unwrap_or(32),
            num_inference_steps: raw.num_inference_steps.unwrap_or(10),
            tokenizer_max_length: raw.tokenizer_max_length.unwrap_or(200),
            min_period: raw.min_period.unwrap_or(4e-3),
            max_period: raw.max_period.unwrap_or(4.0),
            cameras,
            state_dim,
            action_dim,
        };
        cfg.validate().map_err(bad)?;
        Ok(cfg)
    }

    /// Checks the sizes that must agree for the model to be computable at all, so that a bad
    /// file fails here with a sentence rather than deep inside a matmul.
    fn validate(&self) -> Result<(), String> {
        let (v, e) = (&self.vlm, &self.expert);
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
        if vis.image_size % vis.patch_size != 0 || vis.hidden_size % vis.num_attention_heads != 0 {
            return Err("vision image_size must be a multiple of patch_size, hidden_size of num_attention_heads".into());
        }
        Ok(())
    }

    pub fn image_tokens(&self) -> usize {
        self.vision.num_patches()
    }
}
