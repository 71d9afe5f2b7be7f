//! The families the engine runs, and the one place that picks a checkpoint's: each family
//! crate describes itself with a [`Family`] (`vla_pi0::FAMILY`, `vla_pi05::FAMILY`,
//! `vla_groot::FAMILY`), and [`family_of`] asks them in order whether the checkpoint's
//! `config.json` is theirs. Nothing else in the robot layer, the command line or the server
//! names a family.

use std::path::Path;

use vla_core::family::Network;
use vla_core::{CheckpointError, Device, Family, Precision, Result};

/// Every family, in the order they are asked. π0 claims lerobot's `"type": "pi0"`; π0.5 comes
/// last: it takes any config no other family claims (lerobot's and openpi's π0.5 configs share
/// no mark), and its parser names what is wrong with one that is neither.
pub const FAMILIES: [&Family; 3] = [&vla_groot::FAMILY, &vla_pi0::FAMILY, &vla_pi05::FAMILY];

/// The largest `config.json` read (real ones are a few kB).
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The family of the checkpoint in `dir`, from its `config.json`. A missing, unreadable or
/// invalid file is an error naming it.
pub fn family_of(dir: &Path) -> Result<&'static Family> {
    vla_core::weights::require_dir(dir)?;
    let path = dir.join("config.json");
    let text = match std::fs::metadata(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(CheckpointError::NoConfig { path }.into())
        }
        Ok(meta) if meta.len() > MAX_CONFIG_BYTES => {
            return Err(CheckpointError::BadConfig {
                path,
                reason: format!("{} bytes, more than any model config", meta.len()),
            }
            .into())
        }
        _ => std::fs::read_to_string(&path).map_err(|source| CheckpointError::Io {
            path: path.clone(),
            source,
        })?,
    };
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| CheckpointError::BadConfig {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    FAMILIES
        .into_iter()
        .find(|family| (family.claims)(&json))
        .ok_or_else(|| {
            CheckpointError::BadConfig {
                path,
                reason: "no model family claims this config".into(),
            }
            .into()
        })
}

/// A loaded network of whichever family its checkpoint holds.
pub struct Model(Box<dyn Network>);

impl Model {
    /// Loads the checkpoint in `dir` as the network its config names. `extra_config` is a
    /// file a family may need beside the checkpoint (GR00T: Eagle 2.5's `config.json`, `None`
    /// for the one GR00T N1.5 ships with); families that need none ignore it.
    pub fn load(
        dir: &Path,
        extra_config: Option<&Path>,
        precision: Precision,
        device: &Device,
    ) -> Result<Self> {
        let family = family_of(dir)?;
        Ok(Self((family.load_network)(
            dir,
            extra_config,
            precision,
            device,
        )?))
    }
}

impl std::ops::Deref for Model {
    type Target = dyn Network;
    fn deref(&self) -> &Self::Target {
        self.0.as_ref()
    }
}
