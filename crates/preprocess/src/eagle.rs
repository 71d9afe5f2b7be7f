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

/// The Qwen2 tokenizer with Eagle's added tokens, from a `tokenizer.json`.
pub struct EagleTokenizer {
    tokenizer: Tokenizer,
}

impl EagleTokenizer {
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let tokenizer = Tokenizer::from_file(path).map_err(|e| PreprocessError::Tokenizer {
            path: path.to_path_buf(),
            reason: e.to_string(),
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
