//! What a checkpoint's own files leave open, asked the same way by `vla infer`, `vla serve`
//! and the Python package: the tokenizer (no published π0.5 checkpoint ships one), openpi's
//! robot asset, and the prompt format.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use vla_robot::{LoadOptions, PromptFormat, TOKENIZER_FILES};

use crate::source::{is_repo_id, resolve_tokenizer_repo};

/// The load options for checkpoint `dir`, with the tokenizer found (and, from the hub,
/// downloaded) before any weights are read. `tokenizer` is a tokenizer.json or SentencePiece
/// .model file, a directory holding one (GR00T: the Eagle processor directory), or a hub
/// repository id; without it, the checkpoint's own file, else the `tokenizer_name` its
/// policy_preprocessor.json names, through the hub cache.
pub fn load_options(
    dir: &Path,
    tokenizer: Option<&str>,
    asset_id: Option<String>,
    prompt_format: PromptFormat,
) -> Result<LoadOptions> {
    let tokenizer = match tokenizer {
        Some(given) => Some(tokenizer_from(given)?),
        None if tokenizer_in(dir).is_some() => None,
        None => match preprocessor_tokenizer_name(dir)? {
            Some(name) => Some(tokenizer_from(&name).with_context(|| {
                format!(
                    "{} has no tokenizer file and its policy_preprocessor.json names `{name}`; pass --tokenizer PATH to use a local copy",
                    dir.display()
                )
            })?),
            None => None,
        },
    };
    Ok(LoadOptions {
        tokenizer,
        asset_id,
        prompt_format,
    })
}

/// The first tokenizer file in `dir`, in [`TOKENIZER_FILES`] order.
fn tokenizer_in(dir: &Path) -> Option<PathBuf> {
    TOKENIZER_FILES
        .iter()
        .map(|name| dir.join(name))
        .find(|path| path.is_file())
}

/// `--tokenizer`'s value: a file, a directory holding one, or a hub repository id.
fn tokenizer_from(given: &str) -> Result<PathBuf> {
    let path = PathBuf::from(given);
    if path.is_file() {
        return Ok(path);
    }
    // GR00T's Eagle processor directory as lerobot's cache holds it: the slow tokenizer's
    // files, which the GR00T loader assembles itself.
    if path.is_dir() && tokenizer_in(&path).is_none() && path.join("vocab.json").is_file() {
        return Ok(path);
    }
    if path.is_dir() {
        return tokenizer_in(&path).with_context(|| {
            format!(
                "{given}: no tokenizer in this directory (looked for {})",
                TOKENIZER_FILES.join(", ")
            )
        });
    }
    if !path.exists() && is_repo_id(given) {
        let snapshot = resolve_tokenizer_repo(given)?;
        return tokenizer_in(&snapshot)
            .with_context(|| format!("{given}: the hub snapshot holds no tokenizer file"));
    }
    bail!("--tokenizer {given}: no such file, directory or hub repository id (owner/name)")
}

/// lerobot's `TokenizerProcessorStep` saves the tokenizer's hub name, not the tokenizer.
fn preprocessor_tokenizer_name(dir: &Path) -> Result<Option<String>> {
    let path = dir.join("policy_preprocessor.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(None);
    };
    let json: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", path.display()))?;
    let name = json["steps"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|step| step["registry_name"] == "tokenizer_processor")
        .find_map(|step| step["config"]["tokenizer_name"].as_str())
        .map(str::to_string);
    Ok(name)
}
