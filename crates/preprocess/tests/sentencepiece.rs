//! The SentencePiece reader gives exactly the ids of the Python library.
//!
//! Fixtures: tools/preprocess/make_spm_fixtures.py trains small models with
//! the PyPI `sentencepiece` package (PaliGemma-like BPE plus variants that
//! flip one spec flag, no-byte-fallback and unigram models) and records
//! `encode(text, out_type=int)` for a few hundred strings.

mod common;

use std::path::PathBuf;

use serde_json::Value;
use vla_preprocess::*;

/// `VLA_SPM_FIXTURES` points at a directory from `make_spm_fixtures.py --nfkc`
/// (the committed models plus large nmt_nfkc ones); default: the committed fixtures.
fn spm_dir() -> PathBuf {
    match std::env::var_os("VLA_SPM_FIXTURES") {
        Some(dir) => PathBuf::from(dir),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/spm"),
    }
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

#[test]
fn prompt_tokenizer_takes_a_model_file_like_openpi() {
    let cases = cases();
    let prompts = cases["prompts_bpe_paligemma"].as_array().unwrap();
    assert!(prompts.iter().any(|c| c["truncated"].as_bool().unwrap()));
    for c in prompts {
        let max_len = c["max_len"].as_u64().unwrap() as usize;
        let tok = PromptTokenizer::from_file(spm_dir().join("bpe_paligemma.model"), max_len)
            .unwrap_or_else(|e| panic!("{e}"));
        let state: Vec<f32> = c["state"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        let task = c["task"].as_str().unwrap();
        let got = tok.encode(task, &state).unwrap();
        common::assert_tokenized_as(&got, c, task);
    }
}

#[test]
fn tokenizer_json_is_sniffed_whatever_its_name() {
    // Content decides, so a tokenizer.json saved under another name still loads.
    let d = tmpdir("sniff");
    let p = d.join("tokenizer.model");
    std::fs::copy(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tokenizer.json"),
        &p,
    )
    .unwrap();
    let tok = PromptTokenizer::from_file(&p, 32).unwrap();
    assert_eq!(tok.encode("pick", &[0.0]).unwrap().tokens[0], 2);
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vla-spm-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Load `bytes` as a `.model` file through the prompt entry point; return the error.
fn load_err(name: &str, bytes: &[u8]) -> (PathBuf, PreprocessError) {
    let p = tmpdir(name).join(format!("{name}.model"));
    std::fs::write(&p, bytes).unwrap();
    let e = PromptTokenizer::from_file(&p, 48)
        .err()
        .expect("must not load");
    (p, e)
}

fn assert_actionable(p: &std::path::Path, e: &PreprocessError) {
    let msg = e.to_string();
    assert!(
        msg.contains(&p.display().to_string()),
        "names the file: {msg}"
    );
    assert!(!msg.contains('\n'), "one line: {msg}");
    assert!(
        msg.contains("re-download") || msg.contains("tokenizer.json") || msg.contains("use "),
        "says what to do: {msg}"
    );
}

#[test]
fn truncated_and_garbage_models_are_typed_one_line_errors() {
    let good = std::fs::read(spm_dir().join("bpe_paligemma.model")).unwrap();
    for cut in [1, 2, 7, good.len() / 3, good.len() - 1] {
        let (p, e) = load_err("truncated", &good[..cut]);
        assert!(
            matches!(
                e,
                PreprocessError::SentencePiece {
                    source: SpmError::Corrupt { .. },
                    ..
                }
            ),
            "cut at {cut}: {e}"
        );
        assert_actionable(&p, &e);
    }
    for (name, bytes) in [
        ("garbage", &b"\x00\x01\x02 this is not a model \xff\xfe"[..]),
        ("text", &b"hello world, just text\n"[..]),
        ("empty", &b""[..]),
        ("zeros", &[0u8; 64][..]),
    ] {
        let (p, e) = load_err(name, bytes);
        assert!(
            matches!(e, PreprocessError::SentencePiece { .. }),
            "{name}: {e}"
        );
        assert_actionable(&p, &e);
    }
    let e = SentencePiece::from_file("/nope/paligemma_tokenizer.model")
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("/nope/paligemma_tokenizer.model"),
        "{e}"
    );
}

/// A length-delimited protobuf field.
fn field(num: u8, payload: &[u8]) -> Vec<u8> {
    let mut v = vec![num << 3 | 2, payload.len() as u8];
    v.extend_from_slice(payload);
    v
}

/// A model with pieces `<unk>` (UNKNOWN) and `a`, plus the given extra fields.
fn tiny_model(extra: &[u8]) -> Vec<u8> {
    let unk = [field(1, b"<unk>"), vec![3 << 3, 2]].concat();
    let mut m = [field(1, &unk), field(1, &field(1, b"a"))].concat();
    m.extend_from_slice(extra);
    m
}

#[test]
fn unsupported_models_are_refused_not_misencoded() {
    assert!(
        SentencePiece::from_bytes(&tiny_model(&[])).is_ok(),
        "unigram default"
    );
    // trainer_spec.model_type = WORD (3).
    let word = tiny_model(&field(2, &[3 << 3, 3]));
    assert_eq!(
        SentencePiece::from_bytes(&word).err(),
        Some(SpmError::UnsupportedModelType("WORD"))
    );
    // normalizer_spec { name: "nmt_nfkc", precompiled_charsmap: "xx" }: broken.
    let nfkc = tiny_model(&field(
        3,
        &[field(1, b"nmt_nfkc"), field(2, b"xx")].concat(),
    ));
    let e = SentencePiece::from_bytes(&nfkc).err().unwrap();
    assert!(matches!(e, SpmError::Invalid(_)), "{e}");
    assert!(e.to_string().contains("charsmap"), "{e}");
    // No UNKNOWN piece, and a piece defined twice.
    let no_unk = [field(1, &field(1, b"a"))].concat();
    assert!(matches!(
        SentencePiece::from_bytes(&no_unk),
        Err(SpmError::Invalid(_))
    ));
    let twice = tiny_model(&field(1, &field(1, b"a")));
    assert!(matches!(
        SentencePiece::from_bytes(&twice),
        Err(SpmError::Invalid(_))
    ));
}

#[test]
fn corrupted_models_never_panic() {
    // Flip bytes, and cut every other file: each outcome must be Ok or Err,
    // and a model that still loads must encode without panicking. The
    // charsmap models put the darts trie reader under the same abuse.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut rand = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for name in ["bpe_paligemma", "bpe_charsmap", "unigram_charsmap"] {
        let good = std::fs::read(spm_dir().join(format!("{name}.model"))).unwrap();
        let mut loaded = 0;
        for round in 0..300 {
            let mut bytes = good.clone();
            for _ in 0..1 + rand() % 4 {
                let i = (rand() % bytes.len() as u64) as usize;
                bytes[i] = rand() as u8;
            }
            if round % 2 == 1 {
                bytes.truncate(1 + (rand() % bytes.len() as u64) as usize);
            }
            if let Ok(sp) = SentencePiece::from_bytes(&bytes) {
                loaded += 1;
                for text in ["pick up 12 🤖 ₿", "  \t\n", "<seg>x", "fi Ａ\u{3000}é①"] {
                    let _ = sp.encode(text);
                }
            }
        }
        assert!(loaded > 0, "{name}: some flips must leave a loadable model");
    }
}
