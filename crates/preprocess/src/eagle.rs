//! Raw robot inputs → GR00T N1.5 model inputs, as lerobot 0.5.1's GR00T processor pipeline
//! (`GrootPackInputsStep`, `GrootEagleEncodeStep`, `GrootEagleCollateStep`) makes them:
//!
//! * cameras: uint8 frames, each resized to one `size`² tile by torchvision's antialiased
//!   bicubic ([`torch_resize_bicubic_aa`]), then `(x − 127.5) / 127.5` in f32, C×H×W;
//! * prompt: Eagle 2.5's chat template for one user turn — the default system turn, per camera
//!   `<image N><img>` + `<IMG_CONTEXT>` × tokens per image + `</img>`, then the task as Python's
//!   `str([task])` — through the Qwen2 byte-level BPE tokenizer (a `tokenizer.json`);
//! * state: min-max to [−1, 1] with GR00T's own rule (a constant dimension gives 0), zero-padded.

use std::path::Path;

use tokenizers::Tokenizer;

use crate::error::{PreprocessError, Result};
use crate::image::{torch_resize_bicubic_aa, RgbImage};

/// Python's `repr` of a `str`: single quotes unless the text has a `'` and no `"`; backslash,
/// the quote used, `\n`, `\r`, `\t` and other control characters escaped.
fn python_repr(text: &str) -> String {
    let quote = if text.contains('\'') && !text.contains('"') {
        '"'
    } else {
        '\''
    };
    let mut out = String::with_capacity(text.len() + 2);
    out.push(quote);
    for c in text.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if c == quote => {
                out.push('\\');
                out.push(c);
            }
            c if (c as u32) < 0x20 || c as u32 == 0x7f => {
                out.push_str(&format!("\\x{:02x}", c as u32));
            }
            c => out.push(c),
        }
    }
    out.push(quote);
    out
}

/// The prompt text lerobot's GR00T processor tokenizes for `cameras` images and `task`.
pub fn eagle_prompt(task: &str, cameras: usize, tokens_per_image: usize) -> String {
    let mut prompt = String::from(
        "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n<|im_start|>user\n",
    );
    for i in 1..=cameras {
        prompt.push_str(&format!("<image {i}><img>"));
        prompt.push_str(&"<IMG_CONTEXT>".repeat(tokens_per_image));
        prompt.push_str("</img>");
    }
    prompt.push_str(&format!("[{}]", python_repr(task)));
    prompt.push_str("<|im_end|>\n<|im_start|>assistant\n");
    prompt
}

/// The Qwen2 tokenizer with Eagle's added tokens.
pub struct EagleTokenizer {
    tokenizer: Tokenizer,
}

/// Qwen2's pre-tokenizer split, as transformers' `Qwen2Converter` writes it.
const QWEN2_SPLIT: &str = r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+";

impl EagleTokenizer {
    /// From a `tokenizer.json`.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let tokenizer = Tokenizer::from_file(path).map_err(|e| PreprocessError::Tokenizer {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(Self { tokenizer })
    }

    /// From an Eagle processor directory: its `tokenizer.json`, else the slow tokenizer's
    /// files lerobot's cache holds (`vocab.json`, `merges.txt`, the added tokens of
    /// `tokenizer_config.json`), assembled as transformers' `Qwen2TokenizerFast` converts them:
    /// NFC, Qwen2's split and byte-level pre-tokenizer, byte-level BPE without unknown token.
    pub fn load_dir(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let json = dir.join("tokenizer.json");
        if json.is_file() {
            return Self::load(json);
        }
        let read_json = |name: &str| -> Result<serde_json::Value> {
            let path = dir.join(name);
            let text = std::fs::read_to_string(&path).map_err(|e| PreprocessError::Tokenizer {
                path: path.clone(),
                reason: format!("{e} (an Eagle processor directory holds tokenizer.json, or vocab.json, merges.txt and tokenizer_config.json)"),
            })?;
            serde_json::from_str(&text).map_err(|e| PreprocessError::Tokenizer {
                path,
                reason: format!("not valid JSON: {e}"),
            })
        };
        let vocab = read_json("vocab.json")?;
        let config = read_json("tokenizer_config.json")?;
        let merges_path = dir.join("merges.txt");
        let merges_text =
            std::fs::read_to_string(&merges_path).map_err(|e| PreprocessError::Tokenizer {
                path: merges_path.clone(),
                reason: e.to_string(),
            })?;
        let mut merges = Vec::new();
        for (i, line) in merges_text.lines().enumerate() {
            if line.starts_with("#version") || line.is_empty() {
                continue;
            }
            let Some((a, b)) = line.split_once(' ') else {
                return Err(PreprocessError::Tokenizer {
                    path: merges_path,
                    reason: format!("line {}: expected two tokens separated by a space", i + 1),
                });
            };
            merges.push(serde_json::json!([a, b]));
        }
        // transformers writes the added tokens in id order, each as the config declares it.
        let mut added: Vec<(u64, serde_json::Value)> = Vec::new();
        if let Some(decoder) = config["added_tokens_decoder"].as_object() {
            for (id, token) in decoder {
                let Ok(id) = id.parse::<u64>() else {
                    return Err(PreprocessError::Tokenizer {
                        path: dir.join("tokenizer_config.json"),
                        reason: format!("added_tokens_decoder key `{id}` is not a token id"),
                    });
                };
                let flag = |name: &str, default: bool| token[name].as_bool().unwrap_or(default);
                added.push((
                    id,
                    serde_json::json!({
                        "id": id,
                        "content": token["content"].as_str().unwrap_or_default(),
                        "single_word": flag("single_word", false),
                        "lstrip": flag("lstrip", false),
                        "rstrip": flag("rstrip", false),
                        "normalized": flag("normalized", false),
                        "special": flag("special", true),
                    }),
                ));
            }
        }
        added.sort_by_key(|(id, _)| *id);
        let tokenizer = serde_json::json!({
            "version": "1.0",
            "truncation": null,
            "padding": null,
            "added_tokens": added.into_iter().map(|(_, t)| t).collect::<Vec<_>>(),
            "normalizer": {"type": "NFC"},
            "pre_tokenizer": {"type": "Sequence", "pretokenizers": [
                {"type": "Split", "pattern": {"Regex": QWEN2_SPLIT}, "behavior": "Isolated", "invert": false},
                {"type": "ByteLevel", "add_prefix_space": false, "trim_offsets": true, "use_regex": false}
            ]},
            "post_processor": {"type": "TemplateProcessing",
                "single": [{"Sequence": {"id": "A", "type_id": 0}}],
                "pair": [{"Sequence": {"id": "A", "type_id": 0}}, {"Sequence": {"id": "B", "type_id": 1}}],
                "special_tokens": {}},
            "decoder": {"type": "ByteLevel", "add_prefix_space": true, "trim_offsets": true, "use_regex": true},
            "model": {"type": "BPE", "dropout": null, "unk_token": null,
                "continuing_subword_prefix": "", "end_of_word_suffix": "", "fuse_unk": false,
                "byte_fallback": false, "ignore_merges": false, "vocab": vocab, "merges": merges}
        });
        let tokenizer: Tokenizer =
            tokenizer
                .to_string()
                .parse()
                .map_err(|e| PreprocessError::Tokenizer {
                    path: dir.join("vocab.json"),
                    reason: format!("cannot assemble the Qwen2 tokenizer: {e}"),
                })?;
        Ok(Self { tokenizer })
    }

    /// The ids of `prompt` (Qwen2 adds no BOS/EOS).
    pub fn encode(&self, prompt: &str) -> Result<Vec<u32>> {
        let encoding = self
            .tokenizer
            .encode(prompt, false)
            .map_err(|e| PreprocessError::Encode(e.to_string()))?;
        Ok(encoding.get_ids().to_vec())
    }

    /// The prompt of [`eagle_prompt`], tokenized.
    pub fn encode_task(
        &self,
        task: &str,
        cameras: usize,
        tokens_per_image: usize,
    ) -> Result<Vec<u32>> {
        self.encode(&eagle_prompt(task, cameras, tokens_per_image))
    }
}

/// Every camera as one `size`² tile, (cameras, 3, size, size) in [−1, 1] laid out flat.
pub fn eagle_pixel_values(frames: &[RgbImage], size: usize) -> Vec<f32> {
    let plane = size * size;
    let mut out = Vec::with_capacity(frames.len() * 3 * plane);
    for frame in frames {
        let tile = torch_resize_bicubic_aa(frame, size, size);
        for c in 0..3 {
            out.extend((0..plane).map(|i| (tile.data[i * 3 + c] as f32 - 127.5) / 127.5));
        }
    }
    out
}

/// GR00T's min-max normalisation, `2 (x − min) / (max − min) − 1` in f32 (0 where max = min),
/// zero-padded to `padded` values.
pub fn groot_min_max(values: &[f32], min: &[f32], max: &[f32], padded: usize) -> Result<Vec<f32>> {
    if min.len() != values.len() || max.len() != values.len() {
        return Err(PreprocessError::StateLength {
            expected: min.len(),
            got: values.len(),
            origin: format!(
                "the min/max stats have {} and {} values",
                min.len(),
                max.len()
            ),
        });
    }
    if values.len() > padded {
        return Err(PreprocessError::StateLength {
            expected: padded,
            got: values.len(),
            origin: "the model's max_state_dim".into(),
        });
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(PreprocessError::NonFiniteState { index, value });
    }
    let mut out: Vec<f32> = values
        .iter()
        .zip(min.iter().zip(max))
        .map(|(&x, (&lo, &hi))| {
            let denom = hi - lo;
            if denom == 0.0 {
                0.0
            } else {
                2.0 * (x - lo) / denom - 1.0
            }
        })
        .collect();
    out.resize(padded, 0.0);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_repr_picks_quotes_and_escapes_as_python_does() {
        // Expected strings are what CPython 3.12 prints for repr() of each input.
        assert_eq!(
            python_repr("pick up the red block"),
            "'pick up the red block'"
        );
        assert_eq!(python_repr("don't drop it"), "\"don't drop it\"");
        assert_eq!(python_repr("a 'b' \"c\""), "'a \\'b\\' \"c\"'");
        assert_eq!(python_repr("line\nnext\ttab\\"), "'line\\nnext\\ttab\\\\'");
    }
}
