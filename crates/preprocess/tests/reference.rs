//! Parity tests against outputs of the reference Python code, produced by
//! tools/preprocess/make_fixtures.py (openpi_client + tokenizers) and
//! tools/preprocess/make_lerobot_fixtures.py (lerobot 0.6.1 + transformers).

mod common;

use std::path::PathBuf;

use serde_json::Value;
use vla_kernels::test_support::max_abs_diff;
use vla_preprocess::*;

fn fix(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn json(name: &str) -> Value {
    serde_json::from_str(&std::fs::read_to_string(fix(name)).unwrap()).unwrap()
}

fn f32s(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

#[test]
fn resize_with_pad_matches_openpi_client_exactly() {
    let cases = json("images.json");
    let cases = cases.as_array().unwrap();
    assert!(cases.len() >= 10);
    for c in cases {
        let img = load_image(fix(c["input"].as_str().unwrap())).unwrap();
        assert_eq!(
            (img.height, img.width),
            (
                c["height"].as_u64().unwrap() as usize,
                c["width"].as_u64().unwrap() as usize
            )
        );
        let t = c["target"].as_u64().unwrap() as usize;
        let expected = std::fs::read(fix(c["expected_hwc_u8"].as_str().unwrap())).unwrap();
        let got = resize_with_pad(&img, t, t).unwrap();
        assert_eq!((got.width, got.height), (t, t));
        assert_eq!(got.data.len(), expected.len(), "{} -> {t}", c["input"]);
        let diffs = got
            .data
            .iter()
            .zip(&expected)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(
            diffs,
            0,
            "{} -> {t}: {diffs} of {} bytes differ from PIL",
            c["input"],
            expected.len()
        );
    }
}

#[test]
fn chw_and_hwc_buffers_give_the_same_model_image() {
    let img = load_image(fix("img_37x53.png")).unwrap();
    let plane = img.width * img.height;
    let mut chw = vec![0u8; plane * 3];
    for i in 0..plane {
        for c in 0..3 {
            chw[c * plane + i] = img.data[i * 3 + c];
        }
    }
    let a = RgbImage::from_chw(img.width, img.height, &chw).unwrap();
    assert_eq!(a, img);
    let b = RgbImage::from_hwc(img.width, img.height, img.data.clone()).unwrap();
    let pre = ImagePreprocessor::new(48);
    let (ma, mb) = (pre.process(&a).unwrap(), pre.process(&b).unwrap());
    assert_eq!(ma, mb);
    assert!(ma.mask && ma.pixels.len() == 3 * 48 * 48);
    // PNG bytes decode to the same pixels as the file.
    let bytes = std::fs::read(fix("img_37x53.png")).unwrap();
    assert_eq!(decode_image(&bytes).unwrap(), img);
}

#[test]
fn model_image_is_chw_in_minus_one_one() {
    let img = RgbImage::from_hwc(2, 1, vec![0, 255, 51, 128, 1, 254]).unwrap();
    let px = to_model_image(&img);
    // channel-major: R0 R1 G0 G1 B0 B1, value = x / 255 * 2 - 1 in f32
    let want: Vec<f32> = [0u8, 128, 255, 1, 51, 254]
        .iter()
        .map(|&x| x as f32 / 255.0 * 2.0 - 1.0)
        .collect();
    assert_eq!(px, want);
    assert_eq!(px[0], -1.0);
    assert_eq!(px[4 - 2], 1.0);
    let missing = ImagePreprocessor::new(4).process_optional(None).unwrap();
    assert!(
        !missing.mask && missing.pixels.iter().all(|&v| v == -1.0) && missing.pixels.len() == 48
    );
}

#[test]
fn prompts_match_reference_tokenizer() {
    let cases = json("prompts.json");
    for c in cases.as_array().unwrap() {
        let max_len = c["max_len"].as_u64().unwrap() as usize;
        let tok = PromptTokenizer::from_file(fix("tokenizer.json"), max_len).unwrap();
        let task = c["task"].as_str().unwrap();
        let state = f32s(&c["state"]);
        assert_eq!(
            format_prompt(task, &state).unwrap(),
            c["full_prompt"].as_str().unwrap()
        );
        let got = tok.encode(task, &state).unwrap();
        common::assert_tokenized_as(&got, c, task);
        assert_eq!(got.tokens.len(), max_len);
        assert_eq!(got.tokens[0], 2, "BOS first");
        assert_eq!(got.warning(max_len).is_some(), got.truncated);
    }
}

#[test]
fn discretize_matches_numpy_edges() {
    // bins: digitize(x, linspace(-1,1,257)[:-1]) - 1
    assert_eq!(
        discretize_state(&[-1.0, -1.0001, 1.0, 5.0, 0.0, -0.0, 0.0078125, 0.0078124]),
        vec![0, -1, 255, 255, 128, 128, 129, 128]
    );
}

fn check_norm_case(c: &Value) {
    let dir = fix(c["dir"].as_str().unwrap());
    let (norm, warnings) = Normalizer::load(&dir).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    for (s, e) in c["states"]
        .as_array()
        .unwrap()
        .iter()
        .zip(c["expected_states"].as_array().unwrap())
    {
        let got = norm.normalize_state(&f32s(s)).unwrap();
        let want = f32s(e);
        assert_eq!(got.len(), want.len(), "{}", c["dir"]);
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(
                g.to_bits() == w.to_bits(),
                "{}: state[{i}] {g} != reference {w}",
                c["dir"]
            );
        }
    }
    let model_dim = c["model_dim"].as_u64().unwrap() as usize;
    let action_dim = c["action_dim"].as_u64().unwrap() as usize;
    let got = norm
        .unnormalize_actions(&f32s(&c["chunk"]), model_dim, action_dim)
        .unwrap();
    let want = f32s(&c["expected_actions"]);
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(
            g.to_bits() == w.to_bits(),
            "{}: action[{i}] {g} != reference {w}",
            c["dir"]
        );
    }
}

#[test]
fn normalization_matches_lerobot_and_openpi() {
    let cases = json("normalize.json");
    let cases = cases.as_array().unwrap();
    assert_eq!(cases.len(), 3);
    for c in cases {
        check_norm_case(c);
    }
}

#[test]
fn pillow12_pass_order_is_available() {
    // Older Pillow always runs the horizontal pass first; for these inputs
    // that changes some bytes, and PilVersion::Pillow12 reproduces them.
    let cases = json("images_pillow12.json");
    for c in cases.as_array().unwrap() {
        let img = load_image(fix(c["input"].as_str().unwrap())).unwrap();
        let t = c["target"].as_u64().unwrap() as usize;
        let expected = std::fs::read(fix(c["expected_hwc_u8"].as_str().unwrap())).unwrap();
        let got = resize_with_pad_with(&img, t, t, PilVersion::Pillow12).unwrap();
        assert!(
            got.data == expected,
            "{} -> {t} differs from Pillow 12",
            c["input"]
        );
    }
}

/// openpi's own `PaligemmaTokenizer.tokenize` (with and without the state) on the
/// PaliGemma-like SentencePiece model, and lerobot 0.4.4's padded-state prompt through
/// transformers (tools/preprocess/make_prompt_format_fixtures.py).
#[test]
fn prompt_formats_match_their_producers() {
    let cases = json("prompt_formats.json");
    let mut seen = std::collections::BTreeSet::new();
    for c in cases.as_array().unwrap() {
        let max_len = c["max_len"].as_u64().unwrap() as usize;
        let format: PromptFormat = c["format"].as_str().unwrap().parse().unwrap();
        let (file, max_state_dim) = match c["producer"].as_str().unwrap() {
            "openpi" => (fix("spm/bpe_paligemma.model"), 32),
            "lerobot-0.4" => (
                fix("tokenizer.json"),
                c["max_state_dim"].as_u64().unwrap() as usize,
            ),
            other => panic!("unknown producer {other}"),
        };
        let tok = PromptTokenizer::from_file(&file, max_len)
            .unwrap()
            .with_format(format, max_state_dim);
        let task = c["task"].as_str().unwrap();
        let got = tok.encode(task, &f32s(&c["state"])).unwrap();
        common::assert_tokenized_as(&got, c, &format!("{format:?} {task}"));
        seen.insert(format!("{format:?}"));
    }
    assert_eq!(seen.len(), 3, "every format is covered: {seen:?}");
}

#[test]
fn prompt_format_names_parse_and_unknown_ones_say_what_exists() {
    assert_eq!("task-only".parse(), Ok(PromptFormat::TaskOnly));
    assert_eq!("pi05".parse(), Ok(PromptFormat::Pi05));
    let e = "lerobot".parse::<PromptFormat>().unwrap_err();
    assert!(
        e.contains("pi05-padded-state") && e.contains("task-only"),
        "{e}"
    );
}

/// lerobot 0.6.1's `resize_with_pad_torch` as its π0.5 calls it
/// (tools/preprocess/make_torch_resize_fixtures.py): downscale, upscale, both aspect
/// ratios, gray, and a frame already at the resolution.
#[test]
fn lerobot_resize_matches_resize_with_pad_torch() {
    let cases = [
        ("img_100x31", 48),
        ("img_37x53", 32),
        ("img_5x200", 48),
        ("img_300x97", 48),
        ("img_10x7", 32),
        ("img_gray_41x29", 32),
        ("img_224x224", 48),
        ("img_32x32", 32),
    ];
    for (name, size) in cases {
        let img = load_image(fix(&format!("{name}.png"))).unwrap();
        let bytes = std::fs::read(fix(&format!("{name}_torch{size}.f32"))).unwrap();
        let want: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let got = ImagePreprocessor::with_method(size, ResizeMethod::LerobotTorch)
            .process(&img)
            .unwrap();
        let worst = max_abs_diff(name, &got.pixels, &want);
        // An ulp of [0, 1] is 6e-8, twice that after `* 2 - 1`: allow a few.
        assert!(worst <= 5e-7, "{name} -> {size}: max |diff| {worst}");
        // Not what openpi_client's PIL resize gives, where the frame is resized at all.
        let pil = ImagePreprocessor::new(size).process(&img).unwrap();
        let pil_diff = max_abs_diff(name, &pil.pixels, &want);
        assert_eq!(
            pil_diff > 1e-3,
            img.width != size || img.height != size,
            "{name}"
        );
    }
}
