//! What one fuzz case of the server runs, shared by the seeded tests (`tests/fuzz.rs`) and the
//! libFuzzer targets (`fuzz/`), both with `#[path]`: `Ok` accepted, `Err` the typed error's
//! message (which must be one non-empty line), a panic a finding.
#![allow(dead_code)]

use vla_server::codec;
use vla_server::WireObservation;

/// `codec::decode`; what decodes must encode, and decode again.
pub fn codec_decode(bytes: &[u8]) -> Result<(), String> {
    let v = codec::decode(bytes).map_err(|e| e.to_string())?;
    let again = codec::encode(&v).expect("a decoded value encodes");
    codec::decode(&again).expect("an encoded value decodes");
    Ok(())
}

/// `WireObservation::decode`, then every accessor.
pub fn observation(bytes: &[u8]) -> Result<(), String> {
    let obs = WireObservation::decode(bytes).map_err(|e| e.to_string())?;
    check_observation(&obs)
}

/// Every accessor on every top-level key and on the names a policy asks for; an error must be
/// one non-empty line (the server sends it back as the reason).
fn check_observation(obs: &WireObservation) -> Result<(), String> {
    // Names come from the policy's features; the peer's own keys are asked for too (as long as
    // they are printable, like every feature name), to reach each accessor on every value.
    let mut names: Vec<String> = obs
        .keys()
        .filter(|k| !k.chars().any(char::is_control))
        .map(str::to_string)
        .collect();
    names.extend(
        [
            "observation.state",
            "observation.images.base_0_rgb",
            "observation.image",
            "prompt",
            "observation.wrist_image",
            "task",
        ]
        .iter()
        .map(|s| s.to_string()),
    );
    let mut errors: Vec<String> = Vec::new();
    for name in &names {
        let e = [
            obs.image(name).err().map(|e| e.to_string()),
            obs.image_sized(name, 4, 5).err().map(|e| e.to_string()),
            obs.f32_array(name).err().map(|e| e.to_string()),
            obs.f32_vector(name).err().map(|e| e.to_string()),
            obs.f32_vector_len(name, 4).err().map(|e| e.to_string()),
            obs.string(name).err().map(|e| e.to_string()),
            obs.string_opt(name).err().map(|e| e.to_string()),
            obs.f64_scalar(name).err().map(|e| e.to_string()),
        ];
        errors.extend(e.into_iter().flatten());
    }
    match errors
        .iter()
        .find(|m| m.trim().is_empty() || m.contains('\n'))
    {
        Some(bad) => Err(bad.clone()),
        None => Ok(()),
    }
}
