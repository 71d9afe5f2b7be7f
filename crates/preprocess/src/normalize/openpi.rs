//! openpi's `norm_stats.json`: `{"norm_stats": {"state": {mean, std, q01, q99}, "actions": {…}}}`,
//! math as openpi's `transforms.Normalize` / `Unnormalize` (float64, +1e-6).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::stats::{bad, read_json, FeatureStats, Flavor, NormMode};
use crate::error::{PreprocessError, Result};

#[derive(Deserialize)]
struct NormStatsFile {
    norm_stats: Option<BTreeMap<String, FeatureEntry>>,
}

/// One feature's stats; openpi writes all four, older files only mean/std.
#[derive(Deserialize)]
struct FeatureEntry {
    mean: Option<Vec<f64>>,
    std: Option<Vec<f64>>,
    q01: Option<Vec<f64>>,
    q99: Option<Vec<f64>>,
}

impl FeatureEntry {
    fn stat(&self, name: &str) -> Option<&Vec<f64>> {
        match name {
            "mean" => self.mean.as_ref(),
            "std" => self.std.as_ref(),
            "q01" => self.q01.as_ref(),
            "q99" => self.q99.as_ref(),
            _ => None,
        }
    }
}

/// The state and action stats of `path` for `mode` (Quantiles for π0.5, MeanStd for π0).
pub(super) fn load(
    path: &Path,
    mode: NormMode,
) -> Result<(Option<FeatureStats>, Option<FeatureStats>)> {
    let file: NormStatsFile = read_json(path)?;
    let stats = file
        .norm_stats
        .ok_or_else(|| bad(path, "norm_stats", "missing"))?;
    let feature = |name: &str| -> Result<Option<FeatureStats>> {
        let (Some(entry), Some((ka, kb))) = (stats.get(name), mode.stat_names()) else {
            return Ok(None);
        };
        let stat = |k: &str| {
            entry.stat(k).cloned().ok_or_else(|| {
                bad(
                    path,
                    &format!("norm_stats.{name}.{k}"),
                    "missing or not a list",
                )
            })
        };
        let (a, b) = (stat(ka)?, stat(kb)?);
        if a.len() != b.len() {
            return Err(bad(
                path,
                &format!("norm_stats.{name}"),
                format!("{ka} has {} values, {kb} has {}", a.len(), b.len()),
            ));
        }
        Ok(Some(FeatureStats {
            mode,
            flavor: Flavor::Openpi,
            a,
            b,
            origin: path.display().to_string(),
        }))
    };
    Ok((feature("state")?, feature("actions")?))
}

/// `norm_stats.json` in the checkpoint, else openpi's `assets/<asset_id>/norm_stats.json`:
/// the one asset there is, or the one `asset_id` names; several and none named is an error
/// that lists them (taking one silently would normalise for another robot).
pub(super) fn find_stats(dir: &Path, asset_id: Option<&str>) -> Result<Option<PathBuf>> {
    let direct = dir.join("norm_stats.json");
    if direct.is_file() && asset_id.is_none() {
        return Ok(Some(direct));
    }
    // openpi's asset id defaults to the dataset's repo id, so `assets/physical-intelligence/libero/`.
    let mut assets: Vec<String> = Vec::new();
    for entry in std::fs::read_dir(dir.join("assets"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let name = entry.file_name().to_string_lossy().into_owned();
        if entry.path().join("norm_stats.json").is_file() {
            assets.push(name.clone());
        }
        for inner in std::fs::read_dir(entry.path())
            .into_iter()
            .flatten()
            .flatten()
        {
            if inner.path().join("norm_stats.json").is_file() {
                assets.push(format!("{name}/{}", inner.file_name().to_string_lossy()));
            }
        }
    }
    assets.sort();
    let path_of = |asset: &str| dir.join("assets").join(asset).join("norm_stats.json");
    match (asset_id, assets.as_slice()) {
        (Some(asset), _) if assets.iter().any(|a| a == asset) => Ok(Some(path_of(asset))),
        (Some(asset), _) => Err(PreprocessError::UnknownAsset {
            dir: dir.to_path_buf(),
            asset: asset.to_string(),
            candidates: if assets.is_empty() {
                "no assets/*/norm_stats.json".into()
            } else {
                assets.join(", ")
            },
        }),
        (None, []) => Ok(None),
        (None, [one]) => Ok(Some(path_of(one))),
        (None, _) => Err(PreprocessError::AmbiguousAsset {
            dir: dir.to_path_buf(),
            candidates: assets.join(", "),
        }),
    }
}
