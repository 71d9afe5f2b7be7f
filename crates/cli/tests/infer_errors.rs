//! `vla infer` on bad input: a non-zero exit and one `error: …` line on stderr that says what
//! is wrong — no panic, no backtrace. Runs the committed demo checkpoint (weights/demo).

mod common;

use std::path::{Path, PathBuf};

use common::npy_f32;

fn demo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../weights/demo")
}

fn vla(args: &[&str]) -> (Option<i32>, String, String) {
    let out = common::vla_command()
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_ENDPOINT", "http://127.0.0.1:9")
        .output()
        .expect("run vla");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// Runs `vla infer --model weights/demo ARGS`, checks the failure shape and returns the line.
fn fails(args: &[&str]) -> String {
    let model = demo();
    let mut all = vec!["infer", "--model", model.to_str().unwrap()];
    all.extend_from_slice(args);
    let (code, stdout, stderr) = vla(&all);
    assert!(
        matches!(code, Some(c) if c != 0),
        "exit {code:?} for {args:?}\nstdout: {stdout}\nstderr: {stderr}"
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "panic for {args:?}: {stderr}"
    );
    let lines: Vec<&str> = stderr.trim_end().lines().collect();
    assert_eq!(
        lines.len(),
        1,
        "want one stderr line for {args:?}, got: {stderr}"
    );
    assert!(lines[0].starts_with("error: "), "{stderr}");
    lines[0].to_string()
}

fn example() -> String {
    demo().join("example.png").to_str().unwrap().to_string()
}

const STATE: &str = "0,0,0,0,0,0,0,0";

#[test]
fn unreadable_image_is_named() {
    let line = fails(&[
        "--image",
        "/no/such/frame.png",
        "--prompt",
        "pick",
        "--state",
        STATE,
    ]);
    assert!(line.contains("/no/such/frame.png"), "{line}");

    let dir = tempfile::tempdir().unwrap();
    let not_image = dir.path().join("notes.png");
    std::fs::write(&not_image, "not a picture").unwrap();
    let line = fails(&[
        "--image",
        not_image.to_str().unwrap(),
        "--prompt",
        "pick",
        "--state",
        STATE,
    ]);
    assert!(line.contains("notes.png"), "{line}");
}

#[test]
fn wrong_state_length_says_expected_and_got() {
    let line = fails(&[
        "--image",
        &example(),
        "--prompt",
        "pick",
        "--state",
        "1,2,3",
    ]);
    assert!(
        line.contains("3 values") && line.contains("expects 8"),
        "{line}"
    );
}

/// A preprocessing refusal is said once: the cause's text is the message's, so it must not
/// come again as the error's source (anyhow's `{:#}` prints the chain).
#[test]
fn a_missing_state_is_said_once() {
    let line = fails(&["--image", &example(), "--prompt", "pick"]);
    assert!(line.contains("state has 0 values"), "{line}");
    assert_eq!(line.matches("state has 0 values").count(), 1, "{line}");
}

#[test]
fn non_finite_state_is_refused() {
    for (state, what) in [
        ("0,0,NaN,0,0,0,0,0", "NaN"),
        ("0,0,0,inf,0,0,0,0", "inf"),
        ("0,0,0,0,0,0,0,-inf", "-inf"),
    ] {
        let line = fails(&["--image", &example(), "--prompt", "pick", "--state", state]);
        assert!(line.contains(what) && line.contains("finite"), "{line}");
    }
    let line = fails(&[
        "--image",
        &example(),
        "--prompt",
        "pick",
        "--state",
        "0,0,x,0,0,0,0,0",
    ]);
    assert!(line.contains("`x` is not a number"), "{line}");
}

#[test]
fn empty_prompt_is_refused() {
    for prompt in ["", "   "] {
        let line = fails(&["--image", &example(), "--prompt", prompt, "--state", STATE]);
        assert!(line.contains("--prompt is empty"), "{line}");
    }
}

#[test]
fn unknown_camera_lists_the_known_ones() {
    let spec = format!("top_cam={}", example());
    let line = fails(&["--image", &spec, "--prompt", "pick", "--state", STATE]);
    assert!(line.contains("unknown camera `top_cam`"), "{line}");
    assert!(
        line.contains("base_0_rgb, left_wrist_0_rgb, right_wrist_0_rgb"),
        "{line}"
    );
}

#[test]
fn missing_checkpoint_directory() {
    let (code, _, stderr) = vla(&["infer", "--model", "/no/such/ckpt", "--prompt", "x"]);
    assert_eq!(code, Some(1));
    assert_eq!(
        stderr.trim_end(),
        "error: /no/such/ckpt: no such checkpoint directory"
    );
}

// ---- the --inputs contract -------------------------------------------------------------

/// A valid raw-inputs file for the demo checkpoint, with `skip` left out and `noise` of
/// shape `noise` (or none).
fn inputs_file(dir: &Path, skip: &str, noise: Option<&[usize]>) -> PathBuf {
    use safetensors::tensor::TensorView;
    use safetensors::Dtype;
    let image: Vec<u8> = (0..3 * 224 * 224)
        .flat_map(|i| ((i % 200) as f32 / 100.0 - 1.0).to_le_bytes())
        .collect();
    let one = [1u8];
    let tokens: Vec<u8> = (0..48i64)
        .flat_map(|i| (if i < 10 { 2 + i * 7 } else { 0 }).to_le_bytes())
        .collect();
    let mask: Vec<u8> = (0..48).map(|i| u8::from(i < 10)).collect();
    let noise_bytes: Vec<u8> = noise
        .map(|s| {
            (0..s.iter().product::<usize>())
                .flat_map(|i| ((i % 13) as f32 / 6.0 - 1.0).to_le_bytes())
                .collect()
        })
        .unwrap_or_default();
    let mut views = Vec::new();
    for i in 0..3 {
        views.push((
            format!("image{i}"),
            TensorView::new(Dtype::F32, vec![1, 3, 224, 224], &image).unwrap(),
        ));
        views.push((
            format!("image_mask{i}"),
            TensorView::new(Dtype::U8, vec![1], &one).unwrap(),
        ));
    }
    views.push((
        "tokens".into(),
        TensorView::new(Dtype::I64, vec![1, 48], &tokens).unwrap(),
    ));
    views.push((
        "token_mask".into(),
        TensorView::new(Dtype::U8, vec![1, 48], &mask).unwrap(),
    ));
    if let Some(shape) = noise {
        views.push((
            "noise".into(),
            TensorView::new(Dtype::F32, shape.to_vec(), &noise_bytes).unwrap(),
        ));
    }
    views.retain(|(name, _)| name != skip);
    let path = dir.join(format!(
        "inputs_{skip}_{}.safetensors",
        noise.map(|s| s.len()).unwrap_or(0)
    ));
    std::fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
    path
}

#[test]
fn inputs_file_that_works() {
    let dir = tempfile::tempdir().unwrap();
    let path = inputs_file(dir.path(), "", Some(&[1, 50, 32]));
    let model = demo();
    let (code, stdout, stderr) = vla(&[
        "infer",
        "--model",
        model.to_str().unwrap(),
        "--inputs",
        path.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, Some(0), "{stderr}");
    let json: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    // raw inputs give the model's padded actions: chunk × max_action_dim
    assert_eq!(json["actions"].as_array().unwrap().len(), 50);
}

#[test]
fn truncated_or_foreign_inputs_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = inputs_file(dir.path(), "", None);
    let bytes = std::fs::read(&good).unwrap();
    let truncated = dir.path().join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let line = fails(&["--inputs", truncated.to_str().unwrap()]);
    assert!(
        line.contains("truncated.safetensors") && line.contains("not a valid safetensors file"),
        "{line}"
    );

    let foreign = dir.path().join("inputs.npy");
    std::fs::write(&foreign, b"\x93NUMPY\x01\x00 this is not safetensors").unwrap();
    let line = fails(&["--inputs", foreign.to_str().unwrap()]);
    assert!(
        line.contains("inputs.npy") && line.contains("not a valid safetensors file"),
        "{line}"
    );

    let line = fails(&["--inputs", "/no/such/inputs.safetensors"]);
    assert!(
        line.contains("/no/such/inputs.safetensors") && line.contains("cannot read"),
        "{line}"
    );
}

#[test]
fn inputs_file_missing_a_tensor() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["tokens", "token_mask", "image_mask1"] {
        let path = inputs_file(dir.path(), name, None);
        let line = fails(&["--inputs", path.to_str().unwrap()]);
        assert!(line.contains(&format!("missing tensor `{name}`")), "{line}");
    }
    let path = inputs_file(dir.path(), "image0", None);
    let line = fails(&["--inputs", path.to_str().unwrap()]);
    assert!(line.contains("no `image0` tensor"), "{line}");
}

#[test]
fn inputs_file_with_wrong_noise_shape() {
    let dir = tempfile::tempdir().unwrap();
    for shape in [&[1usize, 10, 32][..], &[1, 50, 7], &[50, 32]] {
        let path = inputs_file(dir.path(), "", Some(shape));
        let line = fails(&["--inputs", path.to_str().unwrap()]);
        assert!(
            line.contains("tensor `noise` has shape") && line.contains("expected [1, 50, 32]"),
            "{line}"
        );
    }
}

#[test]
fn noise_npy_with_wrong_shape() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("noise.npy");
    std::fs::write(&path, npy_f32(&[50, 7], &vec![0.0; 350])).unwrap();
    let line = fails(&[
        "--image",
        &example(),
        "--prompt",
        "pick",
        "--state",
        STATE,
        "--noise",
        path.to_str().unwrap(),
    ]);
    assert!(
        line.contains("noise has shape [50, 7]") && line.contains("expected (50, 32)"),
        "{line}"
    );
}
