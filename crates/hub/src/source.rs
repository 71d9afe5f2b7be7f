//! Where a model argument (`vla --model`, `vla.Policy.load`) points: a local checkpoint
//! directory, or a Hugging Face hub repository (`owner/name`) resolved through the hub cache.
//!
//! The cache is the one `huggingface-cli` and `huggingface_hub` use:
//! `$HF_HUB_CACHE`, else `$HF_HOME/hub`, else `~/.cache/huggingface/hub`, laid out as
//! `models--owner--name/{refs/main, snapshots/<commit>/…, blobs/…}`.
//!
//! * `HF_HUB_OFFLINE=1`: the cache only; a complete snapshot is used without any request.
//! * Online: the repository's file list is fetched, and the checkpoint's files (config,
//!   weights, tokenizer, normalisation stats) are downloaded into the cache unless the
//!   cached snapshot already is the hub's current commit. When the hub cannot be reached,
//!   a complete cached snapshot is used as it is.
//! * `HF_TOKEN` (else the token file `huggingface-cli login` writes) authenticates
//!   downloads; `HF_ENDPOINT` changes the hub's address.
//!
//! Without a usable snapshot the error is one line that names the cache folder and the
//! command that fills it.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use vla_text::one_line;

use anyhow::{bail, Result};
use hf_hub::api::sync::ApiBuilder;
use hf_hub::{Cache, Repo, RepoType};
use vla_robot::TOKENIZER_FILES;

/// The checkpoint directory `model` names: a local directory, else a hub repository id
/// resolved through the cache.
pub fn resolve(model: &str) -> Result<PathBuf> {
    let path = PathBuf::from(model);
    if path.is_dir() {
        return Ok(path);
    }
    if !path.exists() && is_repo_id(model) {
        return resolve_hub(model, &hub_cache_dir(), Contents::Checkpoint);
    }
    bail!("{model}: no such checkpoint directory")
}

/// The snapshot folder of hub repository `repo_id` holding a tokenizer (tokenizer.json or
/// a SentencePiece tokenizer.model), from the cache or downloaded into it.
pub fn resolve_tokenizer_repo(repo_id: &str) -> Result<PathBuf> {
    resolve_hub(repo_id, &hub_cache_dir(), Contents::Tokenizer)
}

/// What a repository must hold to be used.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Contents {
    Checkpoint,
    Tokenizer,
}

impl Contents {
    /// Files of a repository that are downloaded.
    fn wanted(self, file: &str) -> bool {
        match self {
            Contents::Checkpoint => wanted(file),
            Contents::Tokenizer => TOKENIZER_FILES.contains(&file),
        }
    }

    /// Why a snapshot folder cannot serve, if it cannot.
    fn incomplete(self, snapshot: &Path) -> Option<String> {
        match self {
            Contents::Checkpoint => incomplete(snapshot),
            Contents::Tokenizer => (!TOKENIZER_FILES.iter().any(|f| snapshot.join(f).is_file()))
                .then(|| "tokenizer.json or tokenizer.model".to_string()),
        }
    }
}

/// `owner/name` as the hub spells repository ids.
pub fn is_repo_id(s: &str) -> bool {
    let ok = |part: &str| {
        !part.is_empty()
            && !part.starts_with(['.', '-'])
            && !part.ends_with('.')
            && !part.contains("..")
            && part
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
    };
    matches!(s.split_once('/'), Some((owner, name)) if ok(owner) && ok(name))
}

/// The hub cache folder, with the precedence `huggingface_hub` uses.
pub fn hub_cache_dir() -> PathBuf {
    let env = |name: &str| {
        std::env::var_os(name)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    if let Some(dir) = env("HF_HUB_CACHE") {
        return dir;
    }
    if let Some(home) = env("HF_HOME") {
        return home.join("hub");
    }
    let home = env("HOME").unwrap_or_else(|| PathBuf::from("."));
    home.join(".cache").join("huggingface").join("hub")
}

fn offline() -> bool {
    std::env::var("HF_HUB_OFFLINE")
        .map(|v| {
            matches!(
                v.trim().to_ascii_lowercase().as_str(),
                "1" | "true" | "yes" | "on"
            )
        })
        .unwrap_or(false)
}

/// Files of a repository that a checkpoint needs.
fn wanted(file: &str) -> bool {
    if file.contains('/') {
        return file.ends_with("/norm_stats.json"); // openpi keeps stats under assets/<robot>/
    }
    file == "config.json"
        || TOKENIZER_FILES.contains(&file)
        || file == "norm_stats.json"
        || file == "model.safetensors"
        || file == "model.safetensors.index.json"
        || (file.starts_with("model-") && file.ends_with(".safetensors"))
        || ((file.starts_with("policy_preprocessor") || file.starts_with("policy_postprocessor"))
            && (file.ends_with(".json") || file.ends_with(".safetensors")))
}

/// Why a snapshot folder cannot serve as a checkpoint, if it cannot.
fn incomplete(snapshot: &Path) -> Option<String> {
    if !snapshot.join("config.json").is_file() {
        return Some("config.json".into());
    }
    if snapshot.join("model.safetensors").is_file() {
        return None;
    }
    let index = snapshot.join("model.safetensors.index.json");
    let Ok(text) = std::fs::read_to_string(&index) else {
        return Some("model.safetensors".into());
    };
    let Ok(json) = serde_json::from_str::<serde_json::Value>(&text) else {
        return Some("a readable model.safetensors.index.json".into());
    };
    let mut shards: Vec<&str> = json["weight_map"]
        .as_object()
        .map(|m| m.values().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    shards.sort_unstable();
    shards.dedup();
    shards
        .into_iter()
        .find(|shard| !snapshot.join(shard).is_file())
        .map(str::to_string)
}

/// The snapshot `refs/main` names, with the reason it is unusable if it is.
fn cached_snapshot(repo_dir: &Path, contents: Contents) -> std::result::Result<PathBuf, String> {
    let commit =
        std::fs::read_to_string(repo_dir.join("refs").join("main")).map_err(|_| String::new())?;
    let snapshot = repo_dir.join("snapshots").join(commit.trim());
    match contents.incomplete(&snapshot) {
        None => Ok(snapshot),
        Some(missing) => Err(format!(" (cached snapshot lacks {missing})")),
    }
}

fn resolve_hub(repo_id: &str, cache_dir: &Path, contents: Contents) -> Result<PathBuf> {
    let repo = Repo::new(repo_id.to_string(), RepoType::Model);
    let repo_dir = cache_dir.join(repo.folder_name());
    let cached = cached_snapshot(&repo_dir, contents);
    let lacks = cached.as_ref().err().cloned().unwrap_or_default();
    let not_cached = |why: &str| {
        anyhow::anyhow!(
            "{repo_id}: not in the local cache ({}){lacks}; download it with `huggingface-cli download {repo_id}` or set HF_HOME{why}",
            repo_dir.display()
        )
    };
    if offline() {
        return cached.map_err(|_| not_cached(" [HF_HUB_OFFLINE is set]"));
    }

    let mut builder = ApiBuilder::from_cache(Cache::new(cache_dir.to_path_buf()))
        .with_progress(std::io::stderr().is_terminal())
        .with_retries(1);
    if let Ok(endpoint) = std::env::var("HF_ENDPOINT") {
        builder = builder.with_endpoint(endpoint);
    }
    if let Ok(token) = std::env::var("HF_TOKEN") {
        builder = builder.with_token(Some(token).filter(|t| !t.trim().is_empty()));
    }
    let api = builder
        .build()
        .map_err(|e| not_cached(&format!(" [hub client: {}]", one_line(&e.to_string()))))?;
    let remote = api.repo(repo.clone());
    let info = match remote.info() {
        Ok(info) => info,
        // Unreachable hub (or no such repo for this token): a complete snapshot still serves.
        Err(e) => {
            return cached.map_err(|_| {
                not_cached(&format!(" [hub unreachable: {}]", one_line(&e.to_string())))
            })
        }
    };
    if let Ok(snapshot) = &cached {
        if snapshot
            .file_name()
            .is_some_and(|name| name == info.sha.as_str())
        {
            return Ok(snapshot.clone());
        }
    }
    let files: Vec<&str> = info
        .siblings
        .iter()
        .map(|s| s.rfilename.as_str())
        .filter(|f| contents.wanted(f))
        .collect();
    let (noun, needed) = match contents {
        Contents::Checkpoint => ("checkpoint", "config.json"),
        Contents::Tokenizer => ("tokenizer", "tokenizer.json or tokenizer.model"),
    };
    if contents == Contents::Checkpoint && !files.contains(&"config.json") || files.is_empty() {
        bail!("{repo_id}: the hub repository has no {needed}, so it is not a {noun}");
    }
    let mut snapshot = None;
    for file in files {
        let path = remote.download(file).map_err(|e| {
            let e = one_line(&e.to_string());
            // A gated repository (PaliGemma's is) answers 401/403 until its licence is accepted.
            let gated = if e.contains("401") || e.contains("403") {
                "; if the repository is gated, accept its licence on huggingface.co with your account and set HF_TOKEN"
            } else {
                ""
            };
            anyhow::anyhow!("{repo_id}: downloading {file} failed: {e}{gated}")
        })?;
        // Top-level files lie in the snapshot folder itself.
        if !file.contains('/') {
            snapshot = path.parent().map(Path::to_path_buf);
        }
    }
    let Some(snapshot) = snapshot else {
        bail!("{repo_id}: the hub repository has no {needed}, so it is not a {noun}");
    };
    if let Some(missing) = contents.incomplete(&snapshot) {
        bail!("{repo_id}: the hub repository lacks {missing}, so it is not a complete {noun}");
    }
    Ok(snapshot)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repo_ids() {
        assert!(is_repo_id("lerobot/pi05_libero"));
        assert!(is_repo_id("google/paligemma-3b-pt-224"));
        for bad in [
            "weights/demo/",
            "/abs/path",
            "a/b/c",
            "./x",
            "../x",
            "x",
            "a/",
            "/b",
            "a b/c",
        ] {
            assert!(!is_repo_id(bad), "{bad}");
        }
    }

    #[test]
    fn wanted_files() {
        for f in [
            "config.json",
            "model.safetensors",
            "model-00001-of-00002.safetensors",
            "model.safetensors.index.json",
            "tokenizer.json",
            "policy_preprocessor.json",
            "policy_postprocessor_step_0_unnormalizer_processor.safetensors",
            "assets/libero/norm_stats.json",
        ] {
            assert!(wanted(f), "{f}");
        }
        for f in [
            "README.md",
            ".gitattributes",
            "train_config.json",
            "optimizer.safetensors",
        ] {
            assert!(!wanted(f), "{f}");
        }
    }
}
