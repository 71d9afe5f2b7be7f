//! What one fuzz case of the preprocessing parsers runs, shared by the seeded tests
//! (`tests/fuzz.rs`) and the libFuzzer targets (`fuzz/`), both with `#[path]`: `Ok` accepted,
//! `Err` the typed error's message (which must be one non-empty line), a panic a finding.
#![allow(dead_code)]

use std::path::Path;

use vla_preprocess::{ImagePreprocessor, Normalizer, PromptTokenizer, RgbImage, SentencePiece};

/// `Normalizer::load` on a checkpoint directory; a loaded normaliser must also run: state of
/// the length its stats fix, a chunk of actions.
pub fn normalizer(dir: &Path) -> Result<(), String> {
    let (norm, _warnings) = Normalizer::load(dir).map_err(|e| e.to_string())?;
    let state = vec![0.25f32; norm.state_dim().unwrap_or(6)];
    norm.normalize_state(&state).map_err(|e| e.to_string())?;
    let action_dim = norm.action_dim().unwrap_or(5).min(32);
    norm.unnormalize_actions(&[0.5; 64], 32, action_dim)
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// `PromptTokenizer::from_file` (tokenizer.json or SentencePiece `.model`), then one encode,
/// which must fill exactly `max_len` tokens and mask entries.
pub fn prompt_tokenizer(path: &Path) -> Result<(), String> {
    let tok = PromptTokenizer::from_file(path, 24).map_err(|e| e.to_string())?;
    let t = tok
        .encode("pick up the red_block\n", &[0.1, -0.5, 0.99, -1.0])
        .map_err(|e| e.to_string())?;
    assert!(
        t.tokens.len() == tok.max_len() && t.mask.len() == tok.max_len(),
        "encode gave {} tokens and {} mask entries, max_len is {}",
        t.tokens.len(),
        t.mask.len(),
        tok.max_len()
    );
    Ok(())
}

/// `SentencePiece::from_bytes`, then encodes whose ids must lie in the vocabulary.
pub fn sentencepiece(bytes: &[u8]) -> Result<(), String> {
    let sp = SentencePiece::from_bytes(bytes).map_err(|e| e.to_string())?;
    for text in [
        "Task: pick up the cube, State: 1 2 255;\nAction: ",
        "  a\u{3000}b  \u{ff21}",
        "",
    ] {
        for id in sp.encode(text) {
            assert!(
                (id as usize) < sp.vocab_size(),
                "id {id} out of the vocabulary"
            );
        }
    }
    Ok(())
}

/// A decoded (or failed) image, then the model-input resize.
pub fn image(decoded: vla_preprocess::Result<RgbImage>) -> Result<(), String> {
    let img = decoded.map_err(|e| e.to_string())?;
    ImagePreprocessor::new(32)
        .process(&img)
        .map_err(|e| e.to_string())?;
    Ok(())
}
