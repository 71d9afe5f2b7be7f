//! The SentencePiece reader gives exactly the ids of the Python library.
//!
//! Fixtures: tools/preprocess/make_spm_fixtures.py trains small models with
//! the PyPI `sentencepiece` package (PaliGemma-like BPE plus variants that
//! flip one spec flag, no-byte-fallback and unigram models) and records
//! `encode(text, out_type=int)` for a few hundred strings.

use std::path::PathBuf;

use serde_json::Value;
use vla_preprocess::*;

fn spm_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/spm")
}

fn cases() -> Value {
    let text = std::fs::read_to_string(spm_dir().join("cases.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn opt_id(v: &Value) -> Option<u32> {
    let id = v.as_i64().unwrap();
    (id >= 0).then_some(id as u32)
}

#[test]
fn every_model_matches_python_sentencepiece() {
    let cases = cases();
    let texts: Vec<&str> = cases["texts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert!(texts.len() >= 300, "fixture has {} strings", texts.len());
    let models = cases["models"].as_object().unwrap();
    assert!(models.len() >= 8);
    let mut failures = Vec::new();
    for (name, want) in models {
        let sp = SentencePiece::from_file(spm_dir().join(format!("{name}.model")))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sp.bos_id(), opt_id(&want["bos_id"]), "{name}");
        assert_eq!(sp.eos_id(), opt_id(&want["eos_id"]), "{name}");
        assert_eq!(sp.pad_id(), opt_id(&want["pad_id"]), "{name}");
        assert_eq!(Some(sp.unk_id()), opt_id(&want["unk_id"]), "{name}");
        assert_eq!(sp.vocab_size() as u64, want["vocab_size"].as_u64().unwrap());
        let ids = want["ids"].as_array().unwrap();
        assert_eq!(ids.len(), texts.len());
        for (text, ids) in texts.iter().zip(ids) {
            let want: Vec<u32> = ids
                .as_array()
                .unwrap()
                .iter()
                .map(|i| i.as_u64().unwrap() as u32)
                .collect();
            let got = sp.encode(text);
            if got != want {
                failures.push(format!("{name} {text:?}:\n  got  {got:?}\n  want {want:?}"));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} mismatches, first ones:\n{}",
        failures.len(),
        failures[..failures.len().min(10)].join("\n")
    );
}

#[test]
fn paligemma_like_model_uses_gemma_special_ids() {
    let sp = SentencePiece::from_file(spm_dir().join("bpe_paligemma.model")).unwrap();
    // <pad>=0 <eos>=1 <bos>=2 <unk>=3, as PaliGemma's tokenizer.
    assert_eq!(
        (sp.pad_id(), sp.eos_id(), sp.bos_id(), sp.unk_id()),
        (Some(0), Some(1), Some(2), 3)
    );
    assert!(sp.encode("").is_empty());
    // An unseen character falls back to its three UTF-8 bytes after "▁".
    assert_eq!(sp.encode("₿").len(), 4);
}
