//! lerobot's `input_features` / `output_features` entries, as every lerobot policy config
//! writes them.

use indexmap::IndexMap;
use serde::Deserialize;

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

/// One entry of `input_features` / `output_features` (lerobot's `PolicyFeature`), as every
/// lerobot policy config writes it.
#[derive(Debug, Clone, Deserialize)]
pub struct Feature {
    #[serde(rename = "type")]
    pub kind: Option<String>,
    #[serde(default)]
    pub shape: Vec<usize>,
}

/// The `VISUAL` entries of a lerobot `input_features` map, in file order.
pub fn camera_features(features: &IndexMap<String, Feature>) -> Vec<CameraFeature> {
    features
        .iter()
        .filter(|(_, f)| f.kind.as_deref() == Some("VISUAL"))
        .map(|(name, f)| CameraFeature {
            name: name.clone(),
            shape: f.shape.clone(),
        })
        .collect()
}
