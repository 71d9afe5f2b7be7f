//! Where `--model` points: a local checkpoint directory.

use std::path::PathBuf;

use anyhow::{bail, Result};

pub fn resolve(model: &str) -> Result<PathBuf> {
    let path = PathBuf::from(model);
    if path.is_dir() {
        return Ok(path);
    }
    bail!("{model}: no such checkpoint directory")
}
