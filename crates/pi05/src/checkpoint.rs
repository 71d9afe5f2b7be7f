//! A π0.5 checkpoint: its `config.json` and its weights (the shared loader of `vla-core`
//! under π0.5's tensor names).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use vla_core::weights::{require_dir, LoadErrors, NameScheme, Weights};
use vla_core::CheckpointError;

use crate::config::{ModelConfig, PolicyType, PI05_TYPE};

/// PaliGemma's token embedding, and the lm_head it is tied to (the only copy some files keep).
const EMBED_TOKENS: &str =
    "paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight";
const LM_HEAD: &str = "paligemma_with_expert.paligemma.lm_head.weight";

/// π0.5: lerobot writes `model.` in front of every name; openpi's PyTorch conversion drops it.
pub const PI05_NAMES: NameScheme = NameScheme {
    model: "π0.5",
    root: "paligemma_with_expert.",
    prefixes: &["model.", ""],
};

#[derive(Debug)]
pub struct Checkpoint {
    dir: PathBuf,
    config: ModelConfig,
    weights: Arc<Weights>,
}

impl Checkpoint {
    /// A π0.5 checkpoint.
    pub fn open(dir: &Path) -> Result<Self, CheckpointError> {
        Self::open_as(dir, &PI05_TYPE, &PI05_NAMES)
    }

    /// A checkpoint of `policy`'s type whose tensors are named by `names` (π0 shares
    /// π0.5's PaliGemma names and its tied embedding).
    pub fn open_as(
        dir: &Path,
        policy: &PolicyType,
        names: &NameScheme,
    ) -> Result<Self, CheckpointError> {
        require_dir(dir)?;
        let config = ModelConfig::from_file_as(&dir.join("config.json"), policy)?;
        let weights = Arc::new(Weights::open(dir, names)?);
        // The token embedding is under either name (see `Pi05::from_var_builder`); with
        // neither, say so rather than name only one of them as missing.
        if !weights.contains(EMBED_TOKENS) && !weights.contains(LM_HEAD) {
            let prefix = weights.name_prefix();
            return Err(CheckpointError::NoEmbedding {
                path: weights.weights_path().to_path_buf(),
                embed_tokens: format!("{prefix}{EMBED_TOKENS}"),
                lm_head: format!("{prefix}{LM_HEAD}"),
            });
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            config,
            weights,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Total bytes of the tensor data in the mapped files.
    pub fn weight_bytes(&self) -> usize {
        self.weights.weight_bytes()
    }

    /// A `VarBuilder` over the checkpoint that converts tensors to `dtype` on `device`.
    /// Errors raised through it are kept, typed, in the returned [`LoadErrors`].
    pub fn var_builder(
        self: &Arc<Self>,
        dtype: DType,
        device: &Device,
    ) -> (VarBuilder<'static>, LoadErrors) {
        self.weights.var_builder(dtype, device)
    }
}
