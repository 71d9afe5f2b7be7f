//! Which observation key feeds which camera of the checkpoint, for clients whose keys are not
//! the checkpoint's feature names.
//!
//! openpi's clients send their robot's own keys and leave the mapping to a per-robot input
//! transform on the server: its LIBERO example sends `observation/image` and
//! `observation/wrist_image`, which openpi's `LiberoInputs` puts into `base_0_rgb` and
//! `left_wrist_0_rgb` (the right wrist zero-filled and masked). A server that only knew its
//! feature names would mask every camera of such a client without a word. So `vla serve
//! --camera-map KEY=CAMERA` says where a key goes (`KEY=` ignores it), and an image-shaped array
//! under a key that is neither a camera nor mapped is refused with the flag to use.

use vla_server::{Value, WireObservation};

/// Client keys mapped to camera feature names, or to nothing (ignored).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraMap {
    /// (client key with `/` as `.`, camera feature name or None)
    entries: Vec<(String, Option<String>)>,
}

/// openpi's LIBERO example (`examples/libero/main.py`) as openpi's `LiberoInputs` maps it.
pub const OPENPI_LIBERO: &[&str] = &[
    "observation/image=base_0_rgb",
    "observation/wrist_image=left_wrist_0_rgb",
];

fn normalize(key: &str) -> String {
    key.replace('/', ".")
}

impl CameraMap {
    /// Parse `KEY=CAMERA` items against the checkpoint's cameras (full feature names such as
    /// `observation.images.base_0_rgb`); CAMERA may be given without `observation.images.`.
    pub fn parse<S: AsRef<str>>(items: &[S], cameras: &[String]) -> Result<Self, String> {
        let mut entries: Vec<(String, Option<String>)> = Vec::new();
        for item in items {
            let item = item.as_ref();
            let Some((key, camera)) = item.split_once('=') else {
                return Err(format!(
                    "--camera-map '{item}': expected KEY=CAMERA (or KEY= to ignore the key)"
                ));
            };
            let key = normalize(key.trim());
            if key.is_empty() {
                return Err(format!("--camera-map '{item}': the key is empty"));
            }
            if entries.iter().any(|(k, _)| *k == key) {
                return Err(format!("--camera-map: '{key}' is mapped twice"));
            }
            let camera = camera.trim();
            let target = if camera.is_empty() {
                None
            } else {
                let full = if camera.starts_with("observation.images.") {
                    camera.to_string()
                } else {
                    format!("observation.images.{camera}")
                };
                if !cameras.contains(&full) {
                    return Err(format!(
                        "--camera-map '{item}': '{camera}' is not a camera of this checkpoint (cameras: {})",
                        cameras.join(", ")
                    ));
                }
                if entries
                    .iter()
                    .any(|(_, c)| c.as_deref() == Some(full.as_str()))
                {
                    return Err(format!("--camera-map: two keys map to '{camera}'"));
                }
                Some(full)
            };
            entries.push((key, target));
        }
        Ok(CameraMap { entries })
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The key whose image feeds `camera` in this observation: a mapped key that is present,
    /// else the camera's own name if present.
    pub fn source<'a>(&'a self, obs: &WireObservation, camera: &'a str) -> Option<&'a str> {
        self.entries
            .iter()
            .find(|(k, c)| c.as_deref() == Some(camera) && obs.contains(k))
            .map(|(k, _)| k.as_str())
            .or_else(|| obs.contains(camera).then_some(camera))
    }

    /// A top-level key that holds an image but feeds no camera: `Some(reason)`.
    pub fn unused_image(&self, obs: &WireObservation, cameras: &[String]) -> Option<String> {
        for key in obs.keys() {
            let name = normalize(key);
            if cameras.contains(&name) || self.entries.iter().any(|(k, _)| *k == name) {
                continue;
            }
            let is_image = match obs.get(key) {
                Some(Value::NdArray(a)) => looks_like_image(&a.shape),
                _ => false,
            };
            if name.starts_with("observation.images.") {
                return Some(format!(
                    "'{key}': not a camera of this checkpoint (cameras: {}; a camera not sent is masked)",
                    cameras.join(", ")
                ));
            }
            if is_image {
                return Some(format!(
                    "'{key}': an image that feeds no camera of this checkpoint (cameras: {}); start vla serve with --camera-map {key}=CAMERA (or {key}= to ignore it)",
                    cameras.join(", ")
                ));
            }
        }
        None
    }
}

/// H×W×3, 3×H×W, or either with a leading batch of 1.
fn looks_like_image(shape: &[usize]) -> bool {
    let s = match shape {
        [1, rest @ ..] if rest.len() == 3 => rest,
        s => s,
    };
    matches!(s, [_, _, 3] | [3, _, _])
}

#[cfg(test)]
mod tests {
    use super::*;
    use vla_server::NdArray;

    fn cams() -> Vec<String> {
        ["base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb"]
            .iter()
            .map(|c| format!("observation.images.{c}"))
            .collect()
    }

    fn frame() -> NdArray {
        NdArray::from_u8(vec![4, 4, 3], vec![7; 48]).unwrap()
    }

    #[test]
    fn openpi_libero_keys_feed_base_and_left_wrist() {
        let map = CameraMap::parse(OPENPI_LIBERO, &cams()).unwrap();
        let obs = WireObservation::new()
            .with("observation/image", frame())
            .with("observation/wrist_image", frame())
            .with("prompt", "x");
        let c = cams();
        assert_eq!(map.source(&obs, &c[0]), Some("observation.image"));
        assert_eq!(map.source(&obs, &c[1]), Some("observation.wrist_image"));
        assert_eq!(map.source(&obs, &c[2]), None);
        assert_eq!(map.unused_image(&obs, &c), None);
    }

    #[test]
    fn an_unmapped_image_is_refused_with_the_flag_to_use() {
        let obs = WireObservation::new()
            .with("observation/image", frame())
            .with(
                "observation/state",
                NdArray::from_f32(vec![8], &[0.0; 8]).unwrap(),
            );
        let reason = CameraMap::default().unused_image(&obs, &cams()).unwrap();
        assert!(
            reason.contains("--camera-map observation/image=CAMERA"),
            "{reason}"
        );
        let ignore = CameraMap::parse(&["observation/image="], &cams()).unwrap();
        assert_eq!(ignore.unused_image(&obs, &cams()), None);
        assert_eq!(ignore.source(&obs, &cams()[0]), None);
    }

    #[test]
    fn bad_maps_name_what_is_wrong() {
        let c = cams();
        let err = |items: &[&str]| CameraMap::parse(items, &c).unwrap_err();
        assert!(err(&["observation/image"]).contains("expected KEY=CAMERA"));
        assert!(err(&["a=wrist"]).contains("'wrist' is not a camera"));
        assert!(err(&["a=base_0_rgb", "a=left_wrist_0_rgb"]).contains("mapped twice"));
        assert!(err(&["a=base_0_rgb", "b=base_0_rgb"]).contains("two keys map"));
        assert!(err(&["=base_0_rgb"]).contains("empty"));
    }

    #[test]
    fn the_camera_own_key_still_works_beside_a_map() {
        let map = CameraMap::parse(&["observation/image=base_0_rgb"], &cams()).unwrap();
        let obs = WireObservation::new().with("observation/images/left_wrist_0_rgb", frame());
        assert_eq!(
            map.source(&obs, &cams()[1]),
            Some("observation.images.left_wrist_0_rgb")
        );
    }
}
