//! The two configs a GR00T N1.5 model is built from: the checkpoint's `config.json`
//! (`GR00TN15Config`: backbone and action-head settings) and Eagle 2.5's `config.json` (the
//! vision tower's and Qwen3's sizes), which published checkpoints do not carry — lerobot reads
//! it from the `lerobot/eagle2hg-processor-groot-n1p5` assets; [`EagleConfig::n1_5`] holds its
//! values.
//!
//! Field names mirror the JSON; unknown fields are ignored (both files carry many that do not
//! change the computation), and every setting this crate does not implement is refused by
//! [`GrootConfig::check`] / [`EagleConfig::check`] with a message naming it.

use std::path::Path;

use serde::Deserialize;
use vla_backbone::SiglipConfig;
use vla_core::CheckpointError;

fn yes() -> bool {
    true
}

/// `GR00TN15Config` as `config.json` stores it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct GrootConfig {
    pub action_dim: usize,
    pub action_horizon: usize,
    pub backbone_cfg: BackboneConfig,
    pub action_head_cfg: ActionHeadConfig,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct BackboneConfig {
    /// Language-model layers kept (the rest are removed at construction); the features are the
    /// last kept layer's output after the final RMSNorm.
    pub select_layer: i64,
    /// `None` in N1.5: the features keep the language model's width.
    #[serde(default)]
    pub project_to_dim: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ActionHeadConfig {
    pub action_dim: usize,
    pub action_horizon: usize,
    #[serde(default = "yes")]
    pub add_pos_embed: bool,
    pub backbone_embedding_dim: usize,
    pub hidden_size: usize,
    pub input_embedding_dim: usize,
    pub max_state_dim: usize,
    #[serde(default = "ActionHeadConfig::default_embodiments")]
    pub max_num_embodiments: usize,
    #[serde(default = "ActionHeadConfig::default_max_seq_len")]
    pub max_seq_len: usize,
    pub num_inference_timesteps: usize,
    #[serde(default = "ActionHeadConfig::default_future_tokens")]
    pub num_target_vision_tokens: usize,
    #[serde(default = "ActionHeadConfig::default_buckets")]
    pub num_timestep_buckets: usize,
    #[serde(default = "yes")]
    pub use_vlln: bool,
    pub diffusion_model_cfg: DitConfig,
    pub vl_self_attention_cfg: TransformerConfig,
}

impl ActionHeadConfig {
    fn default_embodiments() -> usize {
        32
    }
    fn default_max_seq_len() -> usize {
        1024
    }
    fn default_future_tokens() -> usize {
        32
    }
    fn default_buckets() -> usize {
        1000
    }
}

/// The DiT (`diffusion_model_cfg`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct DitConfig {
    pub num_attention_heads: usize,
    pub attention_head_dim: usize,
    pub num_layers: usize,
    pub output_dim: usize,
    #[serde(default)]
    pub cross_attention_dim: Option<usize>,
    #[serde(default)]
    pub interleave_self_attention: bool,
    #[serde(default = "DitConfig::default_norm_type")]
    pub norm_type: String,
    #[serde(default)]
    pub norm_elementwise_affine: bool,
    #[serde(default = "DitConfig::default_eps")]
    pub norm_eps: f64,
    #[serde(default = "yes")]
    pub attention_bias: bool,
    #[serde(default = "DitConfig::default_activation")]
    pub activation_fn: String,
    #[serde(default = "DitConfig::default_sinusoidal")]
    pub positional_embeddings: Option<String>,
}

impl DitConfig {
    fn default_norm_type() -> String {
        "ada_norm".into()
    }
    fn default_eps() -> f64 {
        1e-5
    }
    fn default_activation() -> String {
        "gelu-approximate".into()
    }
    fn default_sinusoidal() -> Option<String> {
        Some("sinusoidal".into())
    }

    pub fn inner_dim(&self) -> usize {
        self.num_attention_heads * self.attention_head_dim
    }

    /// Whether block `i` attends to its own tokens (the odd blocks when interleaved) rather
    /// than to the vision-language features.
    pub fn is_self_attention(&self, block: usize) -> bool {
        self.interleave_self_attention && block % 2 == 1
    }
}

/// The VL self-attention over the backbone features (`vl_self_attention_cfg`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TransformerConfig {
    pub num_attention_heads: usize,
    pub attention_head_dim: usize,
    pub num_layers: usize,
    #[serde(default = "yes")]
    pub attention_bias: bool,
    #[serde(default = "DitConfig::default_activation")]
    pub activation_fn: String,
    #[serde(default = "DitConfig::default_sinusoidal")]
    pub positional_embeddings: Option<String>,
}

impl TransformerConfig {
    pub fn inner_dim(&self) -> usize {
        self.num_attention_heads * self.attention_head_dim
    }
}

/// Eagle 2.5's `config.json`: what the backbone is made of.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EagleConfig {
    pub image_token_index: u32,
    #[serde(default = "EagleConfig::default_connector")]
    pub mlp_connector_layers: usize,
    #[serde(default)]
    pub use_pixel_shuffle: bool,
    /// The vision tower's layer whose output is used; -1 is the last (after `post_layernorm`).
    #[serde(default = "EagleConfig::default_vision_layer")]
    pub select_layer: i64,
    pub text_config: Qwen3Config,
    pub vision_config: VisionConfig,
}

impl EagleConfig {
    fn default_connector() -> usize {
        2
    }
    fn default_vision_layer() -> i64 {
        -1
    }
}

/// Qwen3 (`text_config`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Qwen3Config {
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_attention_heads: usize,
    pub num_key_value_heads: usize,
    pub head_dim: usize,
    pub num_hidden_layers: usize,
    pub vocab_size: usize,
    #[serde(default = "Qwen3Config::default_eps")]
    pub rms_norm_eps: f64,
    /// transformers < 5 writes it here, 5.x under `rope_parameters`.
    #[serde(default)]
    pub rope_theta: Option<f64>,
    #[serde(default)]
    pub rope_parameters: Option<RopeParameters>,
    #[serde(default)]
    pub attention_bias: bool,
    #[serde(default)]
    pub rope_scaling: Option<serde_json::Value>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RopeParameters {
    pub rope_theta: f64,
    #[serde(default)]
    pub rope_type: Option<String>,
}

impl Qwen3Config {
    fn default_eps() -> f64 {
        1e-6
    }

    /// θ of the rotary embedding (Qwen3's default 1e6 when neither field is present).
    pub fn rope_theta(&self) -> f64 {
        self.rope_theta
            .or(self.rope_parameters.as_ref().map(|r| r.rope_theta))
            .unwrap_or(1_000_000.0)
    }
}

/// SigLIP (`vision_config`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct VisionConfig {
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub patch_size: usize,
    pub image_size: usize,
    #[serde(default = "Qwen3Config::default_eps")]
    pub layer_norm_eps: f64,
    #[serde(default = "VisionConfig::default_activation")]
    pub hidden_act: String,
}

impl VisionConfig {
    fn default_activation() -> String {
        "gelu_pytorch_tanh".into()
    }

    pub fn siglip(&self) -> SiglipConfig {
        SiglipConfig {
            hidden_size: self.hidden_size,
            intermediate_size: self.intermediate_size,
            num_hidden_layers: self.num_hidden_layers,
            num_attention_heads: self.num_attention_heads,
            patch_size: self.patch_size,
            image_size: self.image_size,
            layer_norm_eps: self.layer_norm_eps,
        }
    }

    /// Image tokens per camera: one per patch (N1.5 has no pixel shuffle).
    pub fn tokens_per_image(&self) -> usize {
        (self.image_size / self.patch_size).pow(2)
    }
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::BadConfig {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

fn refuse(path: &Path, reason: String) -> CheckpointError {
    CheckpointError::BadConfig {
        path: path.to_path_buf(),
        reason,
    }
}

impl GrootConfig {
    /// Reads and checks a GR00T `config.json`.
    pub fn from_file(path: &Path) -> Result<Self, CheckpointError> {
        let cfg: Self = read_json(path)?;
        cfg.check(path)?;
        Ok(cfg)
    }

    /// Refuses what this crate does not compute (each is a setting N1.5 does not use).
    pub fn check(&self, path: &Path) -> Result<(), CheckpointError> {
        let head = &self.action_head_cfg;
        let dit = &head.diffusion_model_cfg;
        let vl = &head.vl_self_attention_cfg;
        if self.backbone_cfg.select_layer < 1 {
            return Err(refuse(path, format!(
                "backbone_cfg.select_layer {} is not supported (GR00T N1.5 keeps the first 12 language-model layers: use a positive layer count)",
                self.backbone_cfg.select_layer
            )));
        }
        if let Some(dim) = self.backbone_cfg.project_to_dim {
            return Err(refuse(path, format!(
                "backbone_cfg.project_to_dim {dim} is not supported (GR00T N1.5 has null: the features keep the language model's width)"
            )));
        }
        if dit.norm_type != "ada_norm" {
            return Err(refuse(
                path,
                format!(
                "diffusion_model_cfg.norm_type `{}` is not supported (GR00T N1.5 uses ada_norm)",
                dit.norm_type
            ),
            ));
        }
        for (what, act, pos) in [
            (
                "diffusion_model_cfg",
                &dit.activation_fn,
                &dit.positional_embeddings,
            ),
            (
                "vl_self_attention_cfg",
                &vl.activation_fn,
                &vl.positional_embeddings,
            ),
        ] {
            if act != "gelu-approximate" {
                return Err(refuse(path, format!(
                    "{what}.activation_fn `{act}` is not supported (GR00T N1.5 uses gelu-approximate)"
                )));
            }
            if let Some(pos) = pos {
                return Err(refuse(
                    path,
                    format!(
                    "{what}.positional_embeddings `{pos}` is not supported (GR00T N1.5 has null)"
                ),
                ));
            }
        }
        if dit.inner_dim() != head.input_embedding_dim {
            return Err(refuse(
                path,
                format!(
                    "the DiT's width {} × {} differs from input_embedding_dim {}",
                    dit.num_attention_heads, dit.attention_head_dim, head.input_embedding_dim
                ),
            ));
        }
        if head.use_vlln && vl.inner_dim() != head.backbone_embedding_dim {
            return Err(refuse(
                path,
                format!(
                    "the VL self-attention's width {} × {} differs from backbone_embedding_dim {}",
                    vl.num_attention_heads, vl.attention_head_dim, head.backbone_embedding_dim
                ),
            ));
        }
        if head.num_inference_timesteps == 0 {
            return Err(refuse(path, "num_inference_timesteps is 0".into()));
        }
        if head.action_horizon + head.num_target_vision_tokens + 1 > head.max_seq_len
            && head.add_pos_embed
        {
            return Err(refuse(
                path,
                format!(
                    "action_horizon {} exceeds the position table max_seq_len {}",
                    head.action_horizon, head.max_seq_len
                ),
            ));
        }
        Ok(())
    }
}

impl EagleConfig {
    pub fn from_file(path: &Path) -> Result<Self, CheckpointError> {
        let cfg: Self = read_json(path)?;
        cfg.check(path)?;
        Ok(cfg)
    }

    pub fn check(&self, path: &Path) -> Result<(), CheckpointError> {
        if self.mlp_connector_layers != 1 || self.use_pixel_shuffle {
            return Err(refuse(path, format!(
                "mlp_connector_layers {} with use_pixel_shuffle {} is not supported (Eagle 2.5 in GR00T N1.5: 1 and false)",
                self.mlp_connector_layers, self.use_pixel_shuffle
            )));
        }
        if self.select_layer != -1 {
            return Err(refuse(
                path,
                format!(
                    "vision select_layer {} is not supported (GR00T N1.5 uses -1, the last layer)",
                    self.select_layer
                ),
            ));
        }
        let text = &self.text_config;
        if text.rope_scaling.as_ref().is_some_and(|v| !v.is_null()) {
            return Err(refuse(
                path,
                "text_config.rope_scaling is not supported (Qwen3-1.7B has null)".into(),
            ));
        }
        if let Some(kind) = text
            .rope_parameters
            .as_ref()
            .and_then(|r| r.rope_type.as_deref())
        {
            if kind != "default" {
                return Err(refuse(
                    path,
                    format!("text_config rope_type `{kind}` is not supported (default only)"),
                ));
            }
        }
        if text.num_key_value_heads == 0
            || !text
                .num_attention_heads
                .is_multiple_of(text.num_key_value_heads)
        {
            return Err(refuse(
                path,
                format!(
                    "{} query heads cannot share {} key/value heads",
                    text.num_attention_heads, text.num_key_value_heads
                ),
            ));
        }
        if self.vision_config.hidden_act != "gelu_pytorch_tanh" {
            return Err(refuse(
                path,
                format!(
                    "vision hidden_act `{}` is not supported (SigLIP uses gelu_pytorch_tanh)",
                    self.vision_config.hidden_act
                ),
            ));
        }
        Ok(())
    }

    /// Eagle 2.5 as GR00T N1.5 uses it (the config of `lerobot/eagle2hg-processor-groot-n1p5`):
    /// SigLIP So400m/14 at 224 px and Qwen3-1.7B.
    pub fn n1_5() -> Self {
        Self {
            image_token_index: 151_669,
            mlp_connector_layers: 1,
            use_pixel_shuffle: false,
            select_layer: -1,
            text_config: Qwen3Config {
                hidden_size: 2048,
                intermediate_size: 6144,
                num_attention_heads: 16,
                num_key_value_heads: 8,
                head_dim: 128,
                num_hidden_layers: 28,
                vocab_size: 151_680,
                rms_norm_eps: 1e-6,
                rope_theta: Some(1_000_000.0),
                rope_parameters: None,
                attention_bias: false,
                rope_scaling: None,
            },
            vision_config: VisionConfig {
                hidden_size: 1152,
                intermediate_size: 4304,
                num_hidden_layers: 27,
                num_attention_heads: 16,
                patch_size: 14,
                image_size: 224,
                layer_norm_eps: 1e-6,
                hidden_act: "gelu_pytorch_tanh".into(),
            },
        }
    }
}

/// lerobot 0.5.1's `GrootPackInputsStep.embodiment_mapping`: an embodiment tag → the index of
/// its state encoder, action encoder and decoder (`new_embodiment` is the one fine-tunes train).
pub const EMBODIMENT_TAGS: [(&str, usize); 6] = [
    ("new_embodiment", 31),
    ("oxe_droid", 17),
    ("agibot_genie1", 26),
    ("gr1", 24),
    ("so100", 2),
    ("unitree_g1", 3),
];

/// The embodiment id of `tag`, `None` for a tag lerobot does not know (lerobot then silently
/// uses 0; callers should say so instead).
pub fn embodiment_id(tag: &str) -> Option<usize> {
    EMBODIMENT_TAGS
        .iter()
        .find(|(name, _)| *name == tag)
        .map(|&(_, id)| id)
}
