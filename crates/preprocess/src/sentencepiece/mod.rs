//! Pure-Rust SentencePiece `.model` encoder, giving the ids of the Python
//! `sentencepiece` library's `encode(text, out_type=int)`.
//!
//! openpi ships PaliGemma's tokenizer only as `paligemma_tokenizer.model`
//! (BPE, byte fallback, identity normalization), so the engine must read that
//! format itself. BPE and unigram models are supported, with any normalizer
//! rule (identity, or a precompiled charsmap such as `nmt_nfkc`); WORD/CHAR
//! models are refused with a typed error rather than silently misencoded.
//!
//! Pipeline, as sentencepiece_processor.cc: normalize (spaces -> U+2581,
//! dummy prefix, optional whitespace collapsing) -> segment (BPE merges or
//! unigram best path, user-defined symbols kept whole) -> ids, where an
//! unknown piece becomes its UTF-8 bytes `<0xXX>` under byte fallback, and
//! otherwise consecutive unknown pieces collapse into one `<unk>`.

mod bpe;
mod charsmap;
pub(crate) mod error;
mod normalizer;
mod proto;
mod unigram;
mod vocab;

use std::collections::HashMap;
use std::path::Path;

use crate::error::{PreprocessError, Result};
pub use error::SpmError;
use normalizer::Normalizer;
use proto::PieceType;
use vla_text::escape_controls;
use vocab::{UserSymbols, Vocab};

enum Kind {
    Bpe,
    Unigram(unigram::Scores),
}

/// A loaded SentencePiece model, ready to encode.
pub struct SentencePiece {
    kind: Kind,
    vocab: Vocab,
    normalizer: Normalizer,
    /// Ids of `<0x00>`..`<0xFF>` when the model has byte fallback.
    byte_ids: Option<Box<[u32; 256]>>,
    bos_id: Option<u32>,
    eos_id: Option<u32>,
    pad_id: Option<u32>,
}

impl SentencePiece {
    /// Load a `.model` file (a serialized `ModelProto`).
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| PreprocessError::Tokenizer {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Self::from_bytes(&bytes).map_err(|source| PreprocessError::SentencePiece {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Load a serialized `ModelProto`, checking it as the reference loader does.
    pub fn from_bytes(bytes: &[u8]) -> std::result::Result<Self, SpmError> {
        let model = proto::parse(bytes)?;
        if model.pieces.is_empty() {
            return Err(SpmError::Invalid(
                "it has no vocabulary pieces (is this really a .model file?)".into(),
            ));
        }
        if u32::try_from(model.pieces.len()).is_err() {
            return Err(SpmError::Invalid("too many pieces".into()));
        }
        let spec = &model.normalizer;
        let trainer = &model.trainer;
        let is_bpe = match trainer.model_type {
            1 => false,
            2 => true,
            3 => return Err(SpmError::UnsupportedModelType("WORD")),
            _ => return Err(SpmError::UnsupportedModelType("CHAR")),
        };

        let mut pieces = HashMap::new();
        let mut reserved = HashMap::new();
        let mut users = UserSymbols::default();
        let mut unk_id = None;
        let mut bytes_seen: [Option<u32>; 256] = [None; 256];
        for (i, p) in model.pieces.iter().enumerate() {
            let id = i as u32;
            // Escaped: a corrupt file's "piece" may hold newlines, and errors are one line.
            let shown = escape_controls(&String::from_utf8_lossy(&p.piece));
            if p.piece.is_empty() {
                return Err(SpmError::Invalid(format!("piece {i} is empty")));
            }
            let normal = matches!(
                p.kind,
                PieceType::Normal | PieceType::UserDefined | PieceType::Unused
            );
            let map = if normal { &mut pieces } else { &mut reserved };
            if map.insert(p.piece.clone(), id).is_some() {
                return Err(SpmError::Invalid(format!(
                    "piece `{shown}` is defined twice"
                )));
            }
            match p.kind {
                PieceType::UserDefined => users.insert(&p.piece),
                PieceType::Unknown if unk_id.is_some() => {
                    return Err(SpmError::Invalid("more than one unknown piece".into()))
                }
                PieceType::Unknown => unk_id = Some(id),
                PieceType::Byte => {
                    if !trainer.byte_fallback {
                        return Err(SpmError::Invalid(format!(
                            "byte piece `{shown}` found although byte_fallback is off"
                        )));
                    }
                    let Some(b) = piece_to_byte(&p.piece) else {
                        return Err(SpmError::Invalid(format!(
                            "byte piece `{shown}` is invalid"
                        )));
                    };
                    bytes_seen[usize::from(b)] = Some(id);
                }
                _ => {}
            }
        }
        let Some(unk_id) = unk_id else {
            return Err(SpmError::Invalid("it has no unknown (<unk>) piece".into()));
        };
        let byte_ids = if trainer.byte_fallback {
            let mut ids = Box::new([0u32; 256]);
            for (b, seen) in bytes_seen.iter().enumerate() {
                let Some(id) = seen else {
                    return Err(SpmError::Invalid(format!(
                        "byte_fallback is on but byte piece <0x{b:02X}> is missing"
                    )));
                };
                ids[b] = *id;
            }
            Some(ids)
        } else {
            None
        };

        let mut sp = Self {
            kind: Kind::Bpe,
            vocab: Vocab {
                types: model.pieces.iter().map(|p| p.kind).collect(),
                scores: model.pieces.iter().map(|p| p.score).collect(),
                pieces,
                reserved,
                users,
                unk_id,
            },
            normalizer: Normalizer::new(spec, trainer.treat_whitespace_as_suffix)?,
            byte_ids,
            bos_id: None,
            eos_id: None,
            pad_id: None,
        };
        // As SentencePieceProcessor::bos_id(): the named piece, if it is a control piece.
        let control = |sp: &Self, piece: &[u8]| {
            let id = sp.vocab.piece_to_id(piece);
            (sp.vocab.types[id as usize] == PieceType::Control).then_some(id)
        };
        sp.bos_id = control(&sp, &trainer.bos_piece);
        sp.eos_id = control(&sp, &trainer.eos_piece);
        sp.pad_id = control(&sp, &trainer.pad_piece);
        if !is_bpe {
            sp.kind = Kind::Unigram(unigram::Scores::new(&sp.vocab));
        }
        Ok(sp)
    }

    /// Token ids of `text`, without BOS/EOS: Python `sp.encode(text)`.
    pub fn encode(&self, text: &str) -> Vec<u32> {
        let normalized = self.normalizer.normalize(text, &self.vocab.users);
        if normalized.is_empty() {
            return Vec::new();
        }
        let spans = match &self.kind {
            Kind::Bpe => bpe::encode(&self.vocab, &normalized),
            Kind::Unigram(scores) => unigram::encode(&self.vocab, scores, &normalized),
        };
        let mut ids = Vec::with_capacity(spans.len());
        let mut prev_unk = false;
        for span in spans {
            let is_unk = self.vocab.types[span.id as usize] == PieceType::Unknown;
            match (&self.byte_ids, is_unk) {
                (Some(byte_ids), true) => ids.extend(
                    normalized[span.start..span.end]
                        .iter()
                        .map(|&b| byte_ids[usize::from(b)]),
                ),
                // Without byte fallback a run of unknown pieces is one `<unk>`.
                (None, true) if prev_unk => {}
                _ => ids.push(span.id),
            }
            prev_unk = is_unk;
        }
        ids
    }

    /// Number of pieces (the vocabulary size).
    pub fn vocab_size(&self) -> usize {
        self.vocab.types.len()
    }

    /// Id of the trainer's BOS piece, None if the model has none (Python: -1).
    pub fn bos_id(&self) -> Option<u32> {
        self.bos_id
    }

    /// Id of the trainer's EOS piece, None if the model has none (Python: -1).
    pub fn eos_id(&self) -> Option<u32> {
        self.eos_id
    }

    /// Id of the trainer's padding piece, None if the model has none (Python: -1).
    pub fn pad_id(&self) -> Option<u32> {
        self.pad_id
    }

    /// Id of the unknown piece (every valid model has one).
    pub fn unk_id(&self) -> u32 {
        self.vocab.unk_id
    }
}

/// `<0x4A>` -> 0x4A. Exactly the 256 spellings the reference generates
/// (`%02X`: two upper-case hex digits).
fn piece_to_byte(piece: &[u8]) -> Option<u8> {
    let hex = piece.strip_prefix(b"<0x")?.strip_suffix(b">")?;
    if hex.len() != 2 || !hex.iter().all(|c| matches!(c, b'0'..=b'9' | b'A'..=b'F')) {
        return None;
    }
    u8::from_str_radix(std::str::from_utf8(hex).ok()?, 16).ok()
}
