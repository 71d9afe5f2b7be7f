//! Task text + normalised state -> π0.5 token ids.
//!
//! π0.5 feeds the state to the model as text: each normalised value is put in
//! one of 256 bins and written as an integer. Format, cleaning and binning
//! follow lerobot 0.6.1 `Pi05PrepareStateTokenizerProcessorStep` (itself a copy
//! of openpi `PaligemmaTokenizer.tokenize`); tokenization follows lerobot's
//! `TokenizerProcessorStep`: HF tokenizer with special tokens (BOS from the
//! post-processor), right-truncated and right-padded to `max_len`. A
//! SentencePiece `.model` (what openpi ships) goes through openpi
//! `PaligemmaTokenizer.tokenize` instead: `encode(prompt, add_bos=True)`, cut
//! to `max_len` or right-padded with id 0. For PaliGemma both give the same.
//!
//! Producers differ in how the prompt is written and their files do not say
//! which ([`PromptFormat`]); the default is the newest producers'.

use std::path::Path;
use std::str::FromStr;

use tokenizers::{PaddingDirection, PaddingParams, PaddingStrategy, Tokenizer, TruncationParams};

use crate::error::{PreprocessError, Result, Warning};
use crate::sentencepiece::SentencePiece;

/// Bin index per value: numpy `digitize(x, linspace(-1, 1, 257)[:-1]) - 1`.
///
/// The 256 bin edges are -1 + i/128, all exact in binary, and numpy compares
/// the float32 state against float64 edges, so counting edges <= x in f64 is
/// exact. Below -1 gives -1 and >= 1 - 1/128 gives 255, as numpy does.
pub fn discretize_state(normalized_state: &[f32]) -> Vec<i32> {
    normalized_state
        .iter()
        .map(|&x| {
            let x = x as f64;
            let count = (0..256).filter(|&i| -1.0 + i as f64 / 128.0 <= x).count();
            count as i32 - 1
        })
        .collect()
}

/// Python `str.isspace()`: Unicode White_Space plus the ASCII separators
/// U+001C..U+001F, which Rust's `char::is_whitespace` leaves out.
fn py_isspace(c: char) -> bool {
    c.is_whitespace() || ('\u{1c}'..='\u{1f}').contains(&c)
}

fn check_state(state: &[f32]) -> Result<()> {
    if let Some((index, &value)) = state.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(PreprocessError::NonFiniteState { index, value });
    }
    Ok(())
}

/// How a producer writes the task and the state into the prompt. Nothing in a checkpoint's
/// files tells these apart, so the user chooses; the default follows the newest producers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PromptFormat {
    /// `Task: …, State: <bins>;\nAction: ` with the state as the robot has it: lerobot ≥ 0.5
    /// and openpi with `discrete_state_input=True` (its π0.5 default).
    #[default]
    Pi05,
    /// The same text with the state zero-padded to `max_state_dim` before binning, as
    /// lerobot ≤ 0.4.4 wrote it (its fine-tunes were trained on that prompt).
    Pi05PaddedState,
    /// openpi with `discrete_state_input=False` (its `pi05_libero`): BOS, the cleaned task,
    /// then `"\n"` tokenized on its own; the state is not in the prompt.
    TaskOnly,
}

impl PromptFormat {
    pub const NAMES: &'static str = "pi05, pi05-padded-state, task-only";
}

impl FromStr for PromptFormat {
    type Err = String;

    fn from_str(name: &str) -> std::result::Result<Self, String> {
        match name {
            "pi05" => Ok(Self::Pi05),
            "pi05-padded-state" => Ok(Self::Pi05PaddedState),
            "task-only" => Ok(Self::TaskOnly),
            other => Err(format!(
                "unknown prompt format `{other}` (known: {}; pi05-padded-state for lerobot <= 0.4.4 fine-tunes, task-only for openpi's pi05_libero)",
                Self::NAMES
            )),
        }
    }
}

/// `task.strip().replace("_", " ").replace("\n", " ")`, as both producers clean it (no
/// lowercasing; strip happens before the replacements).
fn clean_task(task: &str) -> Result<String> {
    let cleaned = task.trim_matches(py_isspace).replace(['_', '\n'], " ");
    if cleaned.is_empty() {
        // The reference would happily send "Task: , State: …"; for a policy
        // that is never what the operator meant, so refuse it.
        return Err(PreprocessError::EmptyPrompt);
    }
    Ok(cleaned)
}

/// `f"Task: {cleaned_text}, State: {state_str};\nAction: "` (see [`clean_task`]).
pub fn format_prompt(task: &str, normalized_state: &[f32]) -> Result<String> {
    check_state(normalized_state)?;
    let cleaned = clean_task(task)?;
    let bins: Vec<String> = discretize_state(normalized_state)
        .iter()
        .map(|b| b.to_string())
        .collect();
    Ok(format!(
        "Task: {cleaned}, State: {};\nAction: ",
        bins.join(" ")
    ))
}

/// Model-ready prompt tokens, always exactly `max_len` long.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tokenized {
    pub tokens: Vec<i64>,
    /// true for real tokens, false for padding.
    pub mask: Vec<bool>,
    /// The prompt did not fit and its tail was cut off.
    pub truncated: bool,
}

impl Tokenized {
    /// The message to show when the prompt was truncated.
    pub fn warning(&self, max_len: usize) -> Option<Warning> {
        self.truncated.then(|| {
            Warning(format!(
                "prompt + state is longer than tokenizer_max_length={max_len} tokens and was truncated; \
                 shorten the task text"
            ))
        })
    }
}

enum Backend {
    Hf(Box<Tokenizer>),
    /// With the BOS id every π0.5 prompt starts with.
    Spm(Box<SentencePiece>, u32),
}

pub struct PromptTokenizer {
    backend: Backend,
    max_len: usize,
    format: PromptFormat,
    /// The length [`PromptFormat::Pi05PaddedState`] pads the state to.
    max_state_dim: usize,
}

/// A HF `tokenizer.json` is JSON, so its first non-blank byte is `{`; a
/// SentencePiece `.model` is protobuf, whose first byte is a field tag (0x0a
/// for the pieces). The `.json` extension also counts, so a broken JSON file
/// gets the JSON parser's error rather than a protobuf one.
fn is_hf_json(path: &Path, bytes: &[u8]) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        || bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{')
}

impl PromptTokenizer {
    /// Load a HF `tokenizer.json` or a SentencePiece `.model` (told apart by
    /// content: JSON starts with `{`) and fix truncation/padding to `max_len`.
    ///
    /// For a `.model`, see [`SentencePiece`]; BOS is its trainer's BOS piece.
    /// For a `tokenizer.json`, truncation and padding are delegated to the tokenizers library itself
    /// (the same code transformers drives), so special tokens added by the
    /// post-processor are accounted for exactly as in the reference.
    /// Pad id: `<pad>` if the vocab has it, else 0 (openpi pads with 0; Gemma's `<pad>` is 0).
    pub fn from_file(path: impl AsRef<Path>, max_len: usize) -> Result<Self> {
        let path = path.as_ref();
        let err = |reason: String| PreprocessError::Tokenizer {
            path: path.to_path_buf(),
            reason,
        };
        if max_len == 0 {
            return Err(err("tokenizer_max_length must be > 0".into()));
        }
        let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
        if !is_hf_json(path, &bytes) {
            let sp = SentencePiece::from_bytes(&bytes).map_err(|source| {
                PreprocessError::SentencePiece {
                    path: path.to_path_buf(),
                    source,
                }
            })?;
            let Some(bos) = sp.bos_id() else {
                return Err(err(
                    "the SentencePiece model has no BOS control piece, which every π0.5 prompt starts with; \
                     use PaliGemma's paligemma_tokenizer.model"
                        .into(),
                ));
            };
            return Ok(Self {
                backend: Backend::Spm(Box::new(sp), bos),
                max_len,
                format: PromptFormat::default(),
                max_state_dim: 0,
            });
        }
        // tokenizers 0.23 panics (`expect("Helper")` in its decoder deserializer) on a JSON
        // syntax error inside the "decoder" object; checking the syntax first keeps a corrupt
        // file an error.
        serde_json::from_slice::<serde_json::Value>(&bytes)
            .map_err(|e| err(format!("not valid JSON: {e}")))?;
        let mut tokenizer = Tokenizer::from_bytes(&bytes).map_err(|e| err(e.to_string()))?;
        let (pad_id, pad_token) = match tokenizer.token_to_id("<pad>") {
            Some(id) => (id, "<pad>".to_string()),
            None => (0, tokenizer.id_to_token(0).unwrap_or_default()),
        };
        tokenizer
            .with_truncation(Some(TruncationParams {
                max_length: max_len,
                ..Default::default()
            }))
            .map_err(|e| err(e.to_string()))?;
        tokenizer.with_padding(Some(PaddingParams {
            strategy: PaddingStrategy::Fixed(max_len),
            direction: PaddingDirection::Right,
            pad_id,
            pad_token,
            ..Default::default()
        }));
        Ok(Self {
            backend: Backend::Hf(Box::new(tokenizer)),
            max_len,
            format: PromptFormat::default(),
            max_state_dim: 0,
        })
    }

    /// Writes prompts in `format`; `max_state_dim` is the checkpoint's (the length
    /// [`PromptFormat::Pi05PaddedState`] pads the state to).
    pub fn with_format(mut self, format: PromptFormat, max_state_dim: usize) -> Self {
        self.format = format;
        self.max_state_dim = max_state_dim;
        self
    }

    pub fn format(&self) -> PromptFormat {
        self.format
    }

    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// Build the prompt from `task` and the *normalised* state in this tokenizer's
    /// [`PromptFormat`], then tokenize.
    pub fn encode(&self, task: &str, normalized_state: &[f32]) -> Result<Tokenized> {
        match self.format {
            PromptFormat::Pi05 => self.encode_raw(&format_prompt(task, normalized_state)?),
            PromptFormat::Pi05PaddedState => {
                let mut padded = normalized_state.to_vec();
                if padded.len() < self.max_state_dim {
                    padded.resize(self.max_state_dim, 0.0);
                }
                self.encode_raw(&format_prompt(task, &padded)?)
            }
            PromptFormat::TaskOnly => {
                check_state(normalized_state)?;
                self.encode_task_only(&clean_task(task)?)
            }
        }
    }

    /// openpi's `encode(cleaned, add_bos=True) + encode("\n")`, then cut or padded to `max_len`.
    fn encode_task_only(&self, cleaned: &str) -> Result<Tokenized> {
        let (mut tokens, newline): (Vec<i64>, Vec<i64>) = match &self.backend {
            Backend::Spm(sp, bos) => (
                std::iter::once(*bos)
                    .chain(sp.encode(cleaned))
                    .map(i64::from)
                    .collect(),
                sp.encode("\n").into_iter().map(i64::from).collect(),
            ),
            Backend::Hf(tokenizer) => {
                // The tokenizer pads every encoding to max_len; keep only the real tokens.
                let real = |text: &str, special: bool| -> Result<Vec<i64>> {
                    let enc = tokenizer
                        .encode(text, special)
                        .map_err(|e| PreprocessError::Encode(e.to_string()))?;
                    Ok(enc
                        .get_ids()
                        .iter()
                        .zip(enc.get_attention_mask())
                        .filter(|(_, &m)| m != 0)
                        .map(|(&id, _)| i64::from(id))
                        .collect())
                };
                (real(cleaned, true)?, real("\n", false)?)
            }
        };
        tokens.extend(newline);
        Ok(self.fit(tokens))
    }

    /// Tokenize an already formatted prompt (BOS added, padded/truncated).
    pub fn encode_raw(&self, prompt: &str) -> Result<Tokenized> {
        let tokenizer = match &self.backend {
            Backend::Hf(t) => t,
            Backend::Spm(sp, bos) => return Ok(self.spm_encode(sp, *bos, prompt)),
        };
        let enc = tokenizer
            .encode(prompt, true)
            .map_err(|e| PreprocessError::Encode(e.to_string()))?;
        Ok(Tokenized {
            tokens: enc.get_ids().iter().map(|&i| i as i64).collect(),
            mask: enc.get_attention_mask().iter().map(|&m| m != 0).collect(),
            truncated: !enc.get_overflowing().is_empty(),
        })
    }

    /// openpi: BOS + ids; longer is cut to `max_len`, shorter is padded with
    /// 0 (openpi appends `False`, i.e. 0, whatever the pad piece is).
    fn spm_encode(&self, sp: &SentencePiece, bos: u32, prompt: &str) -> Tokenized {
        let tokens: Vec<i64> = std::iter::once(bos)
            .chain(sp.encode(prompt))
            .map(i64::from)
            .collect();
        self.fit(tokens)
    }

    /// Cut to `max_len`, or right-pad with id 0 and a false mask.
    fn fit(&self, mut tokens: Vec<i64>) -> Tokenized {
        let truncated = tokens.len() > self.max_len;
        tokens.truncate(self.max_len);
        let mut mask = vec![true; tokens.len()];
        mask.resize(self.max_len, false);
        tokens.resize(self.max_len, 0);
        Tokenized {
            tokens,
            mask,
            truncated,
        }
    }
}
