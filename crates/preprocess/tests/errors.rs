//! User-input failures are typed errors with actionable one-line messages, never panics.

use std::path::PathBuf;

use vla_preprocess::*;

fn fix(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vla-preprocess-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn unreadable_image_names_the_path() {
    let e = load_image("/nonexistent/cam0.png").unwrap_err();
    assert!(matches!(e, PreprocessError::UnreadableImage { .. }));
    assert!(e.to_string().contains("/nonexistent/cam0.png"), "{e}");
    let d = tmpdir("img");
    let p = d.join("garbage.jpg");
    std::fs::write(&p, b"not an image at all").unwrap();
    let e = load_image(&p).unwrap_err();
    assert!(e.to_string().contains("garbage.jpg"), "{e}");
    assert!(decode_image(b"\x89PNG\r\n\x1a\nbroken").is_err());
}

#[test]
fn bad_buffers_and_degenerate_resize_are_errors() {
    let e = RgbImage::from_hwc(4, 4, vec![0; 47]).unwrap_err();
    assert!(
        e.to_string().contains("48") && e.to_string().contains("47"),
        "{e}"
    );
    assert!(RgbImage::from_chw(4, 4, &[0; 10]).is_err());
    // PIL raises here (width 5 * 32/200 -> 0 pixels); we refuse it too.
    let thin = RgbImage::from_hwc(5, 200, vec![7; 3000]).unwrap();
    assert!(matches!(
        resize_with_pad(&thin, 32, 32),
        Err(PreprocessError::DegenerateResize { .. })
    ));
    let empty = RgbImage::from_hwc(0, 0, vec![]).unwrap();
    assert!(resize_with_pad(&empty, 32, 32).is_err());
}

#[test]
fn state_errors_name_index_and_lengths() {
    let tok = PromptTokenizer::from_file(fix("tokenizer.json"), 32).unwrap();
    let e = tok.encode("pick", &[0.0, f32::NAN]).unwrap_err();
    assert!(
        matches!(e, PreprocessError::NonFiniteState { index: 1, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("state[1]"));
    let e = tok.encode(" \n\t ", &[0.0]).unwrap_err();
    assert!(matches!(e, PreprocessError::EmptyPrompt));

    let (norm, w) = Normalizer::load(fix("ckpt_lerobot_quantiles")).unwrap();
    assert!(w.is_empty());
    let e = norm.normalize_state(&[0.0; 4]).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("expected 6") && msg.contains("got 4") || msg.contains("4 values, expected 6"),
        "{msg}"
    );
    let e = norm
        .normalize_state(&[0.0, 0.0, f32::INFINITY, 0.0, 0.0, 0.0])
        .unwrap_err();
    assert!(e.to_string().contains("state[2]"), "{e}");
    assert!(
        norm.unnormalize_actions(&[0.0; 10], 8, 5).is_err(),
        "10 is not rows of 8"
    );
    assert!(
        norm.unnormalize_actions(&[0.0; 16], 8, 6).is_err(),
        "stats cover 5 action dims"
    );
}

#[test]
fn tokenizer_file_errors_name_the_file() {
    let e = PromptTokenizer::from_file("/nope/tokenizer.json", 48)
        .err()
        .unwrap();
    assert!(e.to_string().contains("/nope/tokenizer.json"), "{e}");
}

#[test]
fn missing_stats_is_identity_with_warning() {
    let d = tmpdir("nostats");
    let (norm, warnings) = Normalizer::load(&d).unwrap();
    assert_eq!(warnings.len(), 1);
    assert!(warnings[0].to_string().contains("no normalisation stats"));
    assert_eq!(norm.normalize_state(&[0.5, -3.0]).unwrap(), vec![0.5, -3.0]);
    assert_eq!(
        norm.unnormalize_actions(&[1.0, 2.0, 3.0, 4.0], 2, 1)
            .unwrap(),
        vec![1.0, 3.0]
    );
}

#[test]
fn bad_stats_files_name_file_and_key() {
    // Broken JSON.
    let d = tmpdir("badjson");
    std::fs::write(d.join("norm_stats.json"), "{ nope").unwrap();
    let e = Normalizer::load(&d).unwrap_err();
    assert!(e.to_string().contains("norm_stats.json"), "{e}");
    // openpi stats without the quantiles π0.5 needs.
    let d = tmpdir("noq");
    std::fs::write(
        d.join("norm_stats.json"),
        r#"{"norm_stats": {"state": {"mean": [0], "std": [1]}}}"#,
    )
    .unwrap();
    let e = Normalizer::load(&d).unwrap_err();
    assert!(e.to_string().contains("norm_stats.state.q01"), "{e}");
    // lerobot config pointing at a safetensors file that lacks q99.
    let d = tmpdir("lerobot");
    let src = fix("ckpt_lerobot_quantiles");
    let cfg = std::fs::read_to_string(src.join("policy_preprocessor.json")).unwrap();
    std::fs::write(d.join("policy_preprocessor.json"), &cfg).unwrap();
    std::fs::write(
        d.join("policy_preprocessor_step_1_normalizer_processor.safetensors"),
        b"\x08\0\0\0\0\0\0\0{}      ",
    )
    .unwrap();
    let e = Normalizer::load(&d).unwrap_err();
    assert!(
        e.to_string()
            .contains("policy_preprocessor_step_1_normalizer_processor.safetensors"),
        "{e}"
    );
    // Mode typo in norm_map.
    std::fs::write(
        d.join("policy_preprocessor.json"),
        cfg.replace("\"STATE\": \"QUANTILES\"", "\"STATE\": \"QUANTILS\""),
    )
    .unwrap();
    let e = Normalizer::load(&d).unwrap_err();
    assert!(e.to_string().contains("norm_map.STATE"), "{e}");
}

/// openpi keeps one `assets/<robot>/norm_stats.json` per robot: one is taken, several need
/// `--asset-id` (the error lists them), and a named one that is not there says what is.
#[test]
fn openpi_assets_are_picked_by_name_or_listed() {
    let stats = std::fs::read(fix("ckpt_openpi").join("norm_stats.json")).unwrap();
    let d = tmpdir("assets");
    let add = |robot: &str| {
        let dir = d.join("assets").join(robot);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("norm_stats.json"), &stats).unwrap();
    };
    add("droid");
    let (one, _) = Normalizer::load(&d).unwrap();
    assert!(
        one.state_dim().is_some(),
        "the single asset's stats are used"
    );
    add("aloha");
    let e = Normalizer::load(&d).unwrap_err().to_string();
    assert!(
        e.contains("several robots (aloha, droid)") && e.contains("--asset-id"),
        "{e}"
    );
    let (picked, _) = Normalizer::load_for_asset(&d, Some("droid")).unwrap();
    assert_eq!(picked, one);
    let e = Normalizer::load_for_asset(&d, Some("libero"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no assets/libero/norm_stats.json") && e.contains("aloha, droid"),
        "{e}"
    );
    // openpi's default asset id is the dataset's repo id: one folder deeper.
    add("physical-intelligence/libero");
    let (nested, _) = Normalizer::load_for_asset(&d, Some("physical-intelligence/libero")).unwrap();
    assert_eq!(nested.state_dim(), one.state_dim());
    assert!(format!("{nested:?}").contains("assets/physical-intelligence/libero/norm_stats.json"));
    let e = Normalizer::load(&d).unwrap_err().to_string();
    assert!(
        e.contains("aloha, droid, physical-intelligence/libero"),
        "{e}"
    );
    // Only listed ids are read: nothing outside assets/ is reachable through the id.
    let e = Normalizer::load_for_asset(&d, Some("../assets/droid"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no assets/../assets/droid"), "{e}");
}

/// A lerobot `state_file` is a file beside the processor file: one naming the directory itself
/// or a file outside it (absolute, `..`, a separator) is refused with the step's key, before any
/// read (an outside file that exists is not read either).
#[test]
fn state_file_outside_the_checkpoint_is_refused() {
    let src = fix("ckpt_lerobot_quantiles");
    let cfg = std::fs::read_to_string(src.join("policy_preprocessor.json")).unwrap();
    let good = "policy_preprocessor_step_1_normalizer_processor.safetensors";
    let d = tmpdir("escape");
    // a readable stats file outside the checkpoint, so only the path check can refuse it
    let outside = d.join("outside.safetensors");
    std::fs::copy(src.join(good), &outside).unwrap();
    let ckpt = d.join("ckpt");
    std::fs::create_dir_all(&ckpt).unwrap();
    let absolute = outside.display().to_string();
    for bad in [
        "",
        ".",
        "..",
        "../outside.safetensors",
        "sub/../../outside.safetensors",
        absolute.as_str(),
        "..\\outside.safetensors",
    ] {
        std::fs::write(
            ckpt.join("policy_preprocessor.json"),
            cfg.replace(
                &format!("\"{good}\""),
                &serde_json::Value::from(bad).to_string(),
            ),
        )
        .unwrap();
        let e = Normalizer::load(&ckpt).unwrap_err().to_string();
        assert!(
            e.contains("state_file")
                && e.contains("must name a safetensors file in the checkpoint directory"),
            "{bad:?}: {e}"
        );
        assert!(!e.contains('\n'), "{bad:?}: {e}");
    }
    // the same file copied inside is read
    std::fs::copy(src.join(good), ckpt.join(good)).unwrap();
    std::fs::write(ckpt.join("policy_preprocessor.json"), &cfg).unwrap();
    std::fs::copy(
        src.join("policy_postprocessor.json"),
        ckpt.join("policy_postprocessor.json"),
    )
    .unwrap();
    std::fs::copy(
        src.join("policy_postprocessor_step_0_unnormalizer_processor.safetensors"),
        ckpt.join("policy_postprocessor_step_0_unnormalizer_processor.safetensors"),
    )
    .unwrap();
    Normalizer::load(&ckpt).expect("the checkpoint's own stats load");
}

/// An image whose header claims more pixels than `MAX_DECODED_IMAGE_BYTES` hold is refused
/// before the pixel buffer is allocated (this 1.6 KB PNG claims 53 x 2 686 997 RGB pixels,
/// 427 MB, which the image crate's own 512 MiB cap lets through), from bytes and from a file.
#[test]
fn image_claiming_too_many_pixels_is_refused_before_allocating() {
    let bytes = std::fs::read(fix("png_claims_427mb.png")).unwrap();
    let want = format!(
        "its header claims more pixels than fit in {} MiB",
        MAX_DECODED_IMAGE_BYTES >> 20
    );
    let e = decode_image(&bytes).unwrap_err().to_string();
    assert!(e.contains(&want), "{e}");
    let e = load_image(fix("png_claims_427mb.png"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&want) && e.contains("png_claims_427mb.png"),
        "{e}"
    );
    // a real frame still decodes
    assert_eq!(
        decode_image(&std::fs::read(fix("img_224x224.png")).unwrap())
            .unwrap()
            .width,
        224
    );
}
