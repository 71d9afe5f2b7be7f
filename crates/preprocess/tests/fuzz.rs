//! Fuzzing every parser of user-supplied preprocessing files: lerobot processor JSON and the
//! normaliser safetensors it names, openpi `norm_stats.json`, HF `tokenizer.json`,
//! SentencePiece `.model` and encoded images. Seeded mutations of the committed fixtures, each
//! case under `catch_unwind` and the allocation guard (see `tests/fuzz/harness.rs`): a bad file
//! must be a `PreprocessError` / `SpmError` with a one-line message, never a panic.

#[path = "fuzz/entry.rs"]
mod entry;
#[path = "../../../tests/fuzz/harness.rs"]
mod harness;

use std::path::{Path, PathBuf};

use harness::{cases, corpus, mutate, mutate_safetensors, replace_number, run_cases, Rng};
use vla_preprocess::*;

fn fix(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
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
        // The key path of a serde error was quoted raw: a key holding a newline split the message.
        ("norm_map key holding a newline", br#"{"steps": [{"registry_name": "normalizer_processor", "config": {"norm_map": {"STA\nTE": 3}}}]}"#.to_vec()),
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
            entry::normalizer(dir.path()).into()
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
            entry::normalizer(dir.path()).into()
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
        ("stats key holding a newline", br#"{"norm_stats": {"sta\nte": 3}}"#.to_vec()),
    ];
    let dir = TempDir::new();
    let target = dir.path().join("norm_stats.json");
    let seed = 0x5eed_0be1;
    let inputs = corpus(seed, cases(3000), &seeds, &regressions, |rng| {
        mutate_json(rng, &seeds)
    });
    run_cases("preprocess/norm_stats.json", seed, inputs, |bytes| {
        std::fs::write(&target, bytes).unwrap();
        entry::normalizer(dir.path()).into()
    });
}

#[test]
fn fuzz_tokenizer_json() {
    let seeds = vec![read(&fix("tokenizer.json"))];
    let regressions: Vec<(&str, Vec<u8>)> = vec![
        ("empty object", b"{}".to_vec()),
        ("null model", br#"{"model": null}"#.to_vec()),
        // cargo fuzz (tokenizer_json): a merge naming a vocabulary entry that holds a newline,
        // once that entry is renamed, made tokenizers quote the token raw: a two-line error.
        ("out-of-vocabulary token holding a newline", {
            let t = String::from_utf8(read(&fix("tokenizer.json"))).unwrap();
            assert!(t.contains(r#""\nAction": 97"#), "fixture has the entry");
            t.replace(r#""\nAction": 97"#, r#""\ntAcoin": 97"#)
                .into_bytes()
        }),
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
        entry::prompt_tokenizer(&target).into()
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
        entry::sentencepiece(bytes).into()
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
        entry::prompt_tokenizer(&target).into()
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

/// PNG/JPEG/BMP dimension fields claiming huge images, on top of the byte mutations.
fn mutate_image(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut data = mutate(rng, seeds, |d| d.len().min(96));
    if rng.chance(1, 4) && data.len() > 32 {
        // 2 686 997: with a width of tens of pixels, between our cap and the image crate's
        let size = *rng.pick(&[
            0xffff_ffffu32,
            0x7fff_ffff,
            2_686_997,
            0x0001_0000,
            0xffff,
            60000,
            0,
        ]);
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
        // cargo fuzz (image): a 1.6 KB PNG whose header claims 53 x 2 686 997 pixels made the
        // decoder allocate 427 MB (under the image crate's 512 MiB cap) before failing.
        (
            "png header claiming 427 MB",
            read(&fix("png_claims_427mb.png")),
        ),
        ("bmp magic only", b"BM".to_vec()),
    ];
    let seed = 0x5eed_1a6e;
    let inputs = corpus(seed, cases(3000), &seeds, &regressions, |rng| {
        mutate_image(rng, &seeds)
    });
    run_cases("preprocess/decode_image", seed, inputs, |bytes| {
        entry::image(decode_image(bytes)).into()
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
        entry::image(load_image(&target)).into()
    });
}
