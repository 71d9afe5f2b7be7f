//! The SentencePiece loader's error type: a leaf, so every sibling module and
//! `crate::error` can name it without importing the rest of the loader.

/// Why a `.model` file cannot be used. Each message says what to do.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SpmError {
    #[error("not a SentencePiece model: {what} at byte {offset} (truncated or corrupt file?); re-download the tokenizer .model")]
    Corrupt { offset: usize, what: &'static str },

    #[error("SentencePiece model type {0} is not supported (only BPE and unigram); pass the tokenizer as a HF tokenizer.json instead")]
    UnsupportedModelType(&'static str),

    #[error("invalid SentencePiece model: {0}; re-download the tokenizer .model")]
    Invalid(String),
}
