//! Fuzzing every parser of user-supplied preprocessing files: lerobot processor JSON and the
//! normaliser safetensors it names, openpi `norm_stats.json`, HF `tokenizer.json`,
//! SentencePiece `.model` and encoded images. Seeded mutations of the committed fixtures, each
//! case under `catch_unwind` and the allocation guard (see `tests/fuzz/harness.rs`): a bad file
//! must be a `PreprocessError` / `SpmError` with a one-line message, never a panic.

#[path = "../../../tests/fuzz/harness.rs"]
mod harness;

use std::path::{Path, PathBuf};

use harness::{cases, corpus, mutate, mutate_safetensors, replace_number, run_cases, Outcome, Rng};
use vla_preprocess::*;

fn fix(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn rejected(e: impl std::fmt::Display) -> Outcome {
    Outcome::Rejected(e.to_string())
}

/// Byte mutations plus numbers swapped for huge / negative / NaN-like spellings.
fn mutate_json(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut data = mutate(rng, seeds, |_| 0);
    if rng.chance(1, 2) {
        for _ in 0..1 + rng.below(3) {
            replace_number(rng, &mut data, 0);
        }
    }
    data
}

/// A loaded normaliser must also run: state of the length its stats fix, a chunk of actions.
fn exercise(norm: &Normalizer) -> Outcome {
    let state = vec![0.25f32; norm.state_dim().unwrap_or(6)];
    if let Err(e) = norm.normalize_state(&state) {
        return rejected(e);
    }
    let action_dim = norm.action_dim().unwrap_or(5).min(32);
    match norm.unnormalize_actions(&[0.5; 64], 32, action_dim) {
        Ok(_) => Outcome::Accepted,
        Err(e) => rejected(e),
    }
}

/// A fresh directory under the system temp dir, removed on drop (as `errors.rs`, no tempfile).
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> Self {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let d =
            std::env::temp_dir().join(format!("vla-preprocess-fuzz-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A temp copy of a fixture checkpoint directory.
fn copy_dir(name: &str) -> TempDir {
    let dir = TempDir::new();
    for entry in std::fs::read_dir(fix(name)).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), dir.path().join(entry.file_name())).unwrap();
    }
    dir
}

fn load_normalizer(dir: &Path) -> Outcome {
    match Normalizer::load(dir) {
        Ok((norm, _warnings)) => exercise(&norm),
        Err(e) => rejected(e),
    }
}

const PRE: &str = "policy_preprocessor.json";
const POST: &str = "policy_postprocessor.json";
const PRE_STATS: &str = "policy_preprocessor_step_1_normalizer_processor.safetensors";
const POST_STATS: &str = "policy_postprocessor_step_0_unnormalizer_processor.safetensors";

#[test]
fn fuzz_lerobot_processor_json() {
    let seeds: Vec<Vec<u8>> = ["ckpt_lerobot_quantiles", "ckpt_lerobot_meanstd"]
        .iter()
        .flat_map(|d| [read(&fix(d).join(PRE)), read(&fix(d).join(POST))])
        .collect();
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("steps not a list", br#"{"steps": 3}"#.to_vec()),
        ("state_file is the directory", br#"{"steps": [{"registry_name": "normalizer_processor", "config": {"norm_map": {"STATE": "QUANTILES"}}, "state_file": "."}]}"#.to_vec()),
        ("state_file empty", br#"{"steps": [{"registry_name": "normalizer_processor", "config": {"norm_map": {"STATE": "MEAN_STD"}}, "state_file": ""}]}"#.to_vec()),
        ("eps NaN-like", br#"{"steps": [{"registry_name": "normalizer_processor", "config": {"eps": 1e309}}]}"#.to_vec()),
    ];
    let dir = copy_dir("ckpt_lerobot_quantiles");
    let seed = 0x5eed_1e70;
    let inputs = corpus(seed, cases(2000), &seeds, &regressions, |rng| {
        let data = mutate_json(rng, &seeds);
        // Half the time the postprocessor is the one broken (the preprocessor stays valid).
        let which = if rng.chance(1, 2) { PRE } else { POST };
        let mut framed = which.as_bytes().to_vec();
        framed.push(0);
        framed.extend(data);
        framed
    });
    let pre = read(&fix("ckpt_lerobot_quantiles").join(PRE));
    let post = read(&fix("ckpt_lerobot_quantiles").join(POST));
    run_cases(
        "preprocess/lerobot processor json",
        seed,
        inputs,
        |framed| {
            // Unframed inputs (seeds, regressions) go to the preprocessor.
            let (which, data) = match framed.iter().position(|&b| b == 0) {
                Some(i) if framed[..i] == *PRE.as_bytes() || framed[..i] == *POST.as_bytes() => {
                    (std::str::from_utf8(&framed[..i]).unwrap(), &framed[i + 1..])
                }
                _ => (PRE, framed),
            };
            std::fs::write(dir.path().join(PRE), if which == PRE { data } else { &pre }).unwrap();
            std::fs::write(
                dir.path().join(POST),
                if which == POST { data } else { &post },
            )
            .unwrap();
            load_normalizer(dir.path())
        },
    );
}

#[test]
fn fuzz_lerobot_stats_safetensors() {
    let seeds: Vec<Vec<u8>> = ["ckpt_lerobot_quantiles", "ckpt_lerobot_meanstd"]
        .iter()
        .flat_map(|d| {
            [
                read(&fix(d).join(PRE_STATS)),
                read(&fix(d).join(POST_STATS)),
            ]
        })
        .collect();
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("empty", Vec::new()),
        ("shape claims 10^12 elements", {
            let h = br#"{"observation.state.q01":{"dtype":"F32","shape":[1000000,1000000],"data_offsets":[0,24]},"observation.state.q99":{"dtype":"F32","shape":[6],"data_offsets":[24,48]}}"#;
            let mut out = (h.len() as u64).to_le_bytes().to_vec();
            out.extend_from_slice(h);
            out.extend_from_slice(&[0; 48]);
            out
        }),
        ("odd byte count for F64", {
            let h = br#"{"observation.state.q01":{"dtype":"F64","shape":[1],"data_offsets":[0,8]},"observation.state.q99":{"dtype":"F64","shape":[1],"data_offsets":[8,16]}}"#;
            let mut out = (h.len() as u64).to_le_bytes().to_vec();
            out.extend_from_slice(h);
            out.extend_from_slice(&[0; 16]);
            out
        }),
    ];
    let dir = copy_dir("ckpt_lerobot_quantiles");
    let seed = 0x5eed_57a7;
    let inputs = corpus(seed, cases(2000), &seeds, &regressions, |rng| {
        mutate_safetensors(rng, &seeds)
    });
    let target = dir.path().join(PRE_STATS);
    run_cases(
        "preprocess/lerobot stats safetensors",
        seed,
        inputs,
        |bytes| {
            std::fs::write(&target, bytes).unwrap();
            load_normalizer(dir.path())
        },
    );
}

#[test]
fn fuzz_openpi_norm_stats() {
    let seeds = vec![read(&fix("ckpt_openpi").join("norm_stats.json"))];
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("stats of different lengths", br#"{"norm_stats": {"state": {"q01": [0, 1], "q99": [1]}}}"#.to_vec()),
        ("empty stats", br#"{"norm_stats": {"state": {"q01": [], "q99": []}, "actions": {"q01": [], "q99": []}}}"#.to_vec()),
        ("huge numbers", br#"{"norm_stats": {"state": {"q01": [-1e308, 1e308], "q99": [1e308, -1e308]}}}"#.to_vec()),
        ("null norm_stats", br#"{"norm_stats": null}"#.to_vec()),
    ];
    let dir = TempDir::new();
    let target = dir.path().join("norm_stats.json");
    let seed = 0x5eed_0be1;
    let inputs = corpus(seed, cases(3000), &seeds, &regressions, |rng| {
        mutate_json(rng, &seeds)
    });
    run_cases("preprocess/norm_stats.json", seed, inputs, |bytes| {
        std::fs::write(&target, bytes).unwrap();
        load_normalizer(dir.path())
    });
}

fn encode_outcome(tok: &PromptTokenizer) -> Outcome {
    match tok.encode("pick up the red_block\n", &[0.1, -0.5, 0.99, -1.0]) {
        Ok(t) if t.tokens.len() == tok.max_len() && t.mask.len() == tok.max_len() => {
            Outcome::Accepted
        }
        Ok(t) => panic!(
            "encode gave {} tokens and {} mask entries, max_len is {}",
            t.tokens.len(),
            t.mask.len(),
            tok.max_len()
        ),
        Err(e) => rejected(e),
    }
}

#[test]
fn fuzz_tokenizer_json() {
    let seeds = vec![read(&fix("tokenizer.json"))];
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("empty object", b"{}".to_vec()),
        ("null model", br#"{"model": null}"#.to_vec()),
        // tokenizers 0.23 panicked ("Helper") on a syntax error inside "decoder".
        ("decoder syntax error", {
            let t = String::from_utf8(read(&fix("tokenizer.json"))).unwrap();
            let at = t.find("\"decoder\"").expect("fixture has a decoder");
            let brace = at + t[at..].find('{').unwrap();
            format!(
                "{}{{\"type\" \"ByteFallback\"}}{}",
                &t[..brace],
                &t[brace + 1..]
            )
            .into_bytes()
        }),
        ("decoder nested past the recursion limit", {
            let t = String::from_utf8(read(&fix("tokenizer.json"))).unwrap();
            let at = t.find("\"decoder\"").expect("fixture has a decoder");
            let brace = at + t[at..].find('{').unwrap();
            format!(
                "{}{}{}{}",
                &t[..brace],
                "[".repeat(200),
                "]".repeat(200),
                &t[brace..]
            )
            .into_bytes()
        }),
    ];
    let dir = TempDir::new();
    let target = dir.path().join("tokenizer.json");
    let seed = 0x5eed_70c1;
    let inputs = corpus(seed, cases(1000), &seeds, &regressions, |rng| {
        mutate_json(rng, &seeds)
    });
    run_cases("preprocess/tokenizer.json", seed, inputs, |bytes| {
        std::fs::write(&target, bytes).unwrap();
        match PromptTokenizer::from_file(&target, 24) {
            Ok(tok) => encode_outcome(&tok),
            Err(e) => rejected(e),
        }
    });
}

fn spm_seeds() -> Vec<Vec<u8>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(fix("spm"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "model"))
        .collect();
    paths.sort();
    assert!(paths.len() >= 10, "SentencePiece fixtures missing");
    paths.iter().map(|p| read(p)).collect()
}

/// Byte strings spliced in by [`mutate_proto`]: overlong / huge varints, group and fixed32
/// wire types, sub-messages with bad enum values.
const PROTO_EDITS: &[&[u8]] = &[
    &[0xff, 0xff, 0xff, 0xff, 0x0f],
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
    &[
        0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x01,
    ],
    &[0x0b],
    &[0x0d, 0, 0, 0x80, 0x7f],
    &[0x1a, 0x02, 0x18, 0x01],
    &[0x12, 0x02, 0x18, 0x07],
];

/// protobuf-aware edits: a length varint somewhere replaced by a huge one, or a field key
/// replaced by one of another wire type.
fn mutate_proto(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut data = mutate(rng, seeds, |d| d.len().min(64));
    if rng.chance(1, 3) && data.len() > 4 {
        let p = rng.below(data.len() - 1);
        let with: &[u8] = PROTO_EDITS[rng.below(PROTO_EDITS.len())];
        let end = (p + with.len()).min(data.len());
        data.splice(p..end, with.iter().copied());
    }
    data
}

#[test]
fn fuzz_sentencepiece_model() {
    let seeds = spm_seeds();
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("empty", Vec::new()),
        (
            "huge piece length",
            vec![0x0a, 0xff, 0xff, 0xff, 0xff, 0x0f],
        ),
        ("one empty piece", vec![0x0a, 0x00]),
        (
            "unk only",
            vec![
                0x0a, 0x09, 0x0a, 0x05, b'<', b'u', b'n', b'k', b'>', 0x18, 0x02,
            ],
        ),
        // Its error message quoted the piece raw, newline and all.
        (
            "byte piece holding a newline",
            vec![0x0a, 0x07, 0x0a, 0x03, b'a', b'\n', b'b', 0x18, 0x06],
        ),
    ];
    let seed = 0x5eed_5b1e;
    let inputs = corpus(seed, cases(6000), &seeds, &regressions, |rng| {
        mutate_proto(rng, &seeds)
    });
    run_cases("preprocess/sentencepiece .model", seed, inputs, |bytes| {
        match SentencePiece::from_bytes(bytes) {
            Ok(sp) => {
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
                Outcome::Accepted
            }
            Err(e) => rejected(e),
        }
    });
}

#[test]
fn fuzz_sentencepiece_through_prompt_tokenizer() {
    let seeds = spm_seeds();
    let dir = TempDir::new();
    let target = dir.path().join("tokenizer.model");
    let seed = 0x5eed_5b1f;
    let inputs = corpus(seed, cases(500), &seeds, &[], |rng| {
        mutate_proto(rng, &seeds)
    });
    run_cases("preprocess/PromptTokenizer .model", seed, inputs, |bytes| {
        std::fs::write(&target, bytes).unwrap();
        match PromptTokenizer::from_file(&target, 24) {
            Ok(tok) => encode_outcome(&tok),
            Err(e) => rejected(e),
        }
    });
}

fn image_seeds() -> Vec<Vec<u8>> {
    let mut seeds: Vec<Vec<u8>> = ["img_10x7.png", "img_gray_41x29.png", "img_37x53.png"]
        .iter()
        .map(|n| read(&fix(n)))
        .collect();
    // JPEG and BMP seeds, encoded here from a PNG fixture (no binary fixtures to commit).
    let img = ::image::load_from_memory(&seeds[2]).unwrap();
    for format in [::image::ImageFormat::Jpeg, ::image::ImageFormat::Bmp] {
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, format).unwrap();
        seeds.push(out.into_inner());
    }
    seeds
}

fn image_outcome(decoded: Result<RgbImage>) -> Outcome {
    match decoded {
        Ok(img) => match ImagePreprocessor::new(32).process(&img) {
            Ok(_) => Outcome::Accepted,
            Err(e) => rejected(e),
        },
        Err(e) => rejected(e),
    }
}

/// PNG/JPEG/BMP dimension fields claiming huge images, on top of the byte mutations.
fn mutate_image(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut data = mutate(rng, seeds, |d| d.len().min(96));
    if rng.chance(1, 4) && data.len() > 32 {
        let size = *rng.pick(&[0xffff_ffffu32, 0x7fff_ffff, 0x0001_0000, 0xffff, 60000, 0]);
        if data.starts_with(b"\x89PNG") {
            // IHDR width / height, big-endian at 16 and 20 (the CRC is left stale or not).
            let at = *rng.pick(&[16usize, 20]);
            data[at..at + 4].copy_from_slice(&size.to_be_bytes());
        } else if data.starts_with(b"BM") {
            let at = *rng.pick(&[18usize, 22]);
            data[at..at + 4].copy_from_slice(&size.to_le_bytes());
        } else if let Some(sof) = data.windows(2).position(|w| w == [0xff, 0xc0]) {
            // JPEG SOF0: height, width as big-endian u16 at +5 and +7.
            let at = sof + *rng.pick(&[5usize, 7]);
            if at + 2 <= data.len() {
                data[at..at + 2].copy_from_slice(&(size as u16).to_be_bytes());
            }
        }
    }
    data
}

#[test]
fn fuzz_decode_image() {
    let seeds = image_seeds();
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("png magic only", b"\x89PNG\r\n\x1a\n".to_vec()),
        // The JPEG decoder's message ended in a newline, so the error was two lines.
        ("jpeg magic only", vec![0xff, 0xd8, 0xff]),
        ("bmp magic only", b"BM".to_vec()),
    ];
    let seed = 0x5eed_1a6e;
    let inputs = corpus(seed, cases(3000), &seeds, &regressions, |rng| {
        mutate_image(rng, &seeds)
    });
    run_cases("preprocess/decode_image", seed, inputs, |bytes| {
        image_outcome(decode_image(bytes))
    });
}

#[test]
fn fuzz_load_image() {
    let seeds = image_seeds();
    let dir = TempDir::new();
    let seed = 0x5eed_1a6f;
    let inputs = corpus(seed, cases(400), &seeds, &[], |rng| {
        mutate_image(rng, &seeds)
    });
    // A file name whose extension lies: load_image guesses the format from the content.
    let target = dir.path().join("cam0.png");
    run_cases("preprocess/load_image", seed, inputs, |bytes| {
        std::fs::write(&target, bytes).unwrap();
        image_outcome(load_image(&target))
    });
}
