//! What a checkpoint's own files leave open, asked the same way by `infer` and `serve`:
//! the tokenizer (no published π0.5 checkpoint ships one), openpi's robot asset, and the
//! prompt format.

use std::path::Path;

use anyhow::Result;
use vla_robot::{LoadOptions, PromptFormat};

#[derive(clap::Args, Debug)]
pub struct CheckpointArgs {
    /// Tokenizer instead of the checkpoint's: a tokenizer.json or SentencePiece .model file,
    /// a directory holding one, or a hub repository id (google/paligemma-3b-pt-224); for GR00T,
    /// the Eagle processor directory (tokenizer.json, or vocab.json + merges.txt). Without
    /// it: the checkpoint's own file, else the tokenizer_name its policy_preprocessor.json
    /// names, through the hub cache.
    #[arg(long, value_name = "FILE|DIR|OWNER/NAME")]
    tokenizer: Option<String>,
    /// openpi checkpoints with stats for several robots: the `assets/NAME/norm_stats.json` to use.
    #[arg(long, value_name = "NAME")]
    asset_id: Option<String>,
    /// How the prompt is written: pi05 (lerobot >= 0.5, openpi's default), pi05-padded-state
    /// (fine-tunes saved by lerobot <= 0.4.4), task-only (openpi's pi05_libero:
    /// discrete_state_input=False).
    #[arg(long, default_value = "pi05", value_name = "FORMAT")]
    prompt_format: PromptFormat,
}

impl CheckpointArgs {
    /// The load options for checkpoint `dir` ([`vla_hub::load_options`]), with the tokenizer
    /// found (and, from the hub, downloaded) before any weights are read.
    pub fn load_options(&self, dir: &Path) -> Result<LoadOptions> {
        vla_hub::load_options(
            dir,
            self.tokenizer.as_deref(),
            self.asset_id.clone(),
            self.prompt_format,
        )
    }
}
