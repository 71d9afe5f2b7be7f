//! lerobot 0.6.1's processor files: `policy_preprocessor.json` / `policy_postprocessor.json`
//! list processor steps; the (un)normaliser step names a `state_file` safetensors holding
//! `<feature>.<stat>` tensors (e.g. `observation.state.q01`, `action.q99`). Math as
//! `_NormalizationMixin._apply_transform`, in float32.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use super::stats::{bad, read_json, FeatureStats, Flavor, NormMode};
use crate::error::Result;

#[derive(Deserialize)]
pub(super) struct ProcessorFile {
    steps: Vec<ProcessorStep>,
}

impl ProcessorFile {
    /// The first step registered as `registry_name`, with its index (for error paths).
    pub(super) fn step(&self, registry_name: &str) -> Option<(usize, &ProcessorStep)> {
        self.steps
            .iter()
            .enumerate()
            .find(|(_, s)| s.registry_name.as_deref() == Some(registry_name))
    }
}

#[derive(Deserialize)]
pub(super) struct ProcessorStep {
    pub(super) registry_name: Option<String>,
    /// Each reader parses the configs of its own steps; others may hold anything.
    pub(super) config: Option<serde_json::Value>,
    state_file: Option<String>,
}

#[derive(Deserialize)]
struct NormalizerConfig {
    eps: Option<f64>,
    #[serde(default)]
    norm_map: BTreeMap<String, NormMode>,
    #[serde(default)]
    features: BTreeMap<String, FeatureSpec>,
}

#[derive(Deserialize)]
struct FeatureSpec {
    #[serde(rename = "type")]
    kind: Option<String>,
}

/// One feature's stats from the processor file `config_path`'s step `registry_name`: the
/// feature of type `feature_type` (`preferred_key` if several), `None` where lerobot skips
/// normalisation (no such step, IDENTITY, no saved stats).
pub(super) fn load_feature(
    dir: &Path,
    config_path: &Path,
    registry_name: &str,
    feature_type: &str,
    preferred_key: &str,
) -> Result<Option<FeatureStats>> {
    let file: ProcessorFile = read_json(config_path)?;
    let Some((index, step)) = file.step(registry_name) else {
        return Ok(None);
    };
    let config = step
        .config
        .as_ref()
        .ok_or_else(|| bad(config_path, "config", "missing in normaliser step"))?;
    let config: NormalizerConfig = serde_path_to_error::deserialize(config).map_err(|e| {
        let key = format!("steps[{index}].config.{}", e.path());
        bad(config_path, &key, e.into_inner().to_string())
    })?;
    let eps = config.eps.unwrap_or(1e-8) as f32;
    let mode = config
        .norm_map
        .get(feature_type)
        .copied()
        .unwrap_or(NormMode::Identity);
    // The feature key: the one of this type, preferring the standard name.
    let mut keys: Vec<&str> = config
        .features
        .iter()
        .filter(|(_, f)| f.kind.as_deref() == Some(feature_type))
        .map(|(k, _)| k.as_str())
        .collect();
    keys.sort_by_key(|k| *k != preferred_key);
    let key = keys.first().copied().unwrap_or(preferred_key);
    let Some((sa, sb)) = mode.stat_names() else {
        return Ok(None);
    };
    let Some(stats) = StateFile::open(dir, config_path, index, step)? else {
        return Ok(None); // no stats saved: lerobot skips normalisation
    };
    // lerobot would silently skip a feature whose stats are absent; a π0.5 checkpoint
    // configured for quantiles without them is broken, so say so.
    let read = |stat: &str| -> Result<Vec<f64>> {
        let name = format!("{key}.{stat}");
        stats.values(&name)?.ok_or_else(|| {
            bad(
                &stats.path,
                &name,
                format!("missing; {mode:?} normalisation needs {sa} and {sb}"),
            )
        })
    };
    let (a, b) = (read(sa)?, read(sb)?);
    if a.len() != b.len() {
        return Err(bad(
            &stats.path,
            key,
            format!("{sa} has {} values, {sb} has {}", a.len(), b.len()),
        ));
    }
    Ok(Some(FeatureStats {
        mode,
        flavor: Flavor::Lerobot { eps },
        a,
        b,
        origin: stats.path.display().to_string(),
    }))
}

/// A processor step's `state_file`: the safetensors of `<feature>.<stat>` tensors beside the
/// processor file.
pub(super) struct StateFile {
    pub(super) path: std::path::PathBuf,
    bytes: Vec<u8>,
}

impl StateFile {
    /// Step `index` of `config_path`'s state file, `None` when the step saved none.
    pub(super) fn open(
        dir: &Path,
        config_path: &Path,
        index: usize,
        step: &ProcessorStep,
    ) -> Result<Option<Self>> {
        let Some(file) = &step.state_file else {
            return Ok(None);
        };
        // lerobot writes a file name beside the processor file; anything else would read the
        // directory itself or a file outside the checkpoint.
        let plain = !file.contains(['/', '\\'])
            && matches!(
                Path::new(file).components().collect::<Vec<_>>()[..],
                [std::path::Component::Normal(_)]
            );
        if !plain {
            return Err(bad(
                config_path,
                &format!("steps[{index}].state_file"),
                format!(
                    "must name a safetensors file in the checkpoint directory, got `{}`",
                    file.escape_debug()
                ),
            ));
        }
        let path = dir.join(file);
        let bytes = std::fs::read(&path).map_err(|e| bad(&path, "-", e.to_string()))?;
        safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| bad(&path, "-", e.to_string()))?;
        Ok(Some(Self { path, bytes }))
    }

    /// Tensor `name` as f64 values (stored F32 or F64), `None` if the file lacks it.
    pub(super) fn values(&self, name: &str) -> Result<Option<Vec<f64>>> {
        let tensors = safetensors::SafeTensors::deserialize(&self.bytes)
            .map_err(|e| bad(&self.path, "-", e.to_string()))?;
        let Ok(t) = tensors.tensor(name) else {
            return Ok(None);
        };
        let data = t.data();
        Ok(Some(match t.dtype() {
            safetensors::Dtype::F32 => data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            safetensors::Dtype::F64 => data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            other => {
                return Err(bad(
                    &self.path,
                    name,
                    format!("dtype {other:?} not supported (want F32 or F64)"),
                ))
            }
        }))
    }
}
