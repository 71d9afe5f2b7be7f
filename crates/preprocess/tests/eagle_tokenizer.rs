//! The Eagle processor directory as lerobot's cache holds it — the slow tokenizer's
//! vocab.json, merges.txt and tokenizer_config.json, no tokenizer.json — gives the ids of the
//! tokenizer.json that transformers' `Qwen2TokenizerFast` conversion wrote from the same files
//! (tests/fixtures/groot_tiny/eagle, by tools/reference/groot/make_groot_fixture.py).

use std::path::PathBuf;

use vla_preprocess::eagle::{eagle_prompt, EagleTokenizer};

fn eagle() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/groot_tiny/eagle")
}

#[test]
fn vocab_and_merges_give_the_ids_of_transformers_tokenizer_json() {
    let slow = tempfile::tempdir().unwrap();
    for file in ["vocab.json", "merges.txt", "tokenizer_config.json"] {
        std::fs::copy(eagle().join(file), slow.path().join(file)).unwrap();
    }
    let assembled = EagleTokenizer::load_dir(slow.path()).unwrap();
    let converted = EagleTokenizer::load(eagle().join("tokenizer.json")).unwrap();
    let texts = [
        eagle_prompt("pick up the red block", 2, 4),
        eagle_prompt("don't drop it, it's the one I'll need", 1, 3),
        "Put 12 cubes\n\n  in the bowl\t— now!".to_string(),
        "ÉCLAIR café naïve 北京 🤖 e\u{301}".to_string(),
        "<|im_start|>user\n<img><IMG_CONTEXT></img>x<|im_end|><|endoftext|>".to_string(),
        "   leading and trailing   ".to_string(),
    ];
    for text in &texts {
        let want = converted.encode(text).unwrap();
        assert!(!want.is_empty());
        assert_eq!(assembled.encode(text).unwrap(), want, "{text:?}");
    }
}

#[test]
fn a_directory_without_the_tokenizer_files_says_what_it_needs() {
    let empty = tempfile::tempdir().unwrap();
    let err = EagleTokenizer::load_dir(empty.path())
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("tokenizer.json") && err.contains("vocab.json"),
        "{err}"
    );
}
