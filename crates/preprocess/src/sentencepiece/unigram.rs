//! Unigram segmentation: the best-scoring path through all vocabulary pieces,
//! as `EncodeOptimized` in unigram_model.cc (the encoder the Python library
//! uses by default).
//!
//! The float widths follow the C++ expressions exactly, because ties and
//! near-ties decide the ids: piece candidates are summed in f64 (the
//! `user-defined ? length * max_score - 0.1 : score` ternary is a double) and
//! stored as f32, while the unknown-character candidate is summed in f32.

use super::normalizer::one_char_len;
use super::proto::PieceType;
use super::vocab::{Span, Vocab};

/// `kUnkPenalty`: an unknown character scores this much below the worst piece.
const UNK_PENALTY: f32 = 10.0;

#[derive(Clone, Copy)]
struct Best {
    id: u32,
    score: f32,
    /// Where the last piece of the best path ending here starts; None until reached.
    starts_at: Option<usize>,
}

pub(crate) struct Scores {
    min: f32,
    max: f32,
    /// Longest normal / user-defined / unused piece in bytes: no longer match exists.
    max_piece_len: usize,
}

impl Scores {
    pub(crate) fn new(m: &Vocab) -> Self {
        // Same seeds as the reference (FLT_MAX / FLT_MIN, the latter being the
        // smallest *positive* float), over NORMAL pieces only.
        let (mut min, mut max) = (f32::MAX, f32::MIN_POSITIVE);
        for (score, kind) in m.scores.iter().zip(&m.types) {
            if *kind == PieceType::Normal {
                min = min.min(*score);
                max = max.max(*score);
            }
        }
        let max_piece_len = m.pieces.keys().map(Vec::len).max().unwrap_or(0);
        Self {
            min,
            max,
            max_piece_len,
        }
    }
}

pub(crate) fn encode(m: &Vocab, s: &Scores, text: &[u8]) -> Vec<Span> {
    let size = text.len();
    let unk_score = s.min - UNK_PENALTY;
    let mut best = vec![
        Best {
            id: m.unk_id,
            score: 0.0,
            starts_at: None,
        };
        size + 1
    ];

    let mut start = 0;
    while start < size {
        let here = best[start].score;
        let mblen = one_char_len(text[start]).min(size - start);
        let mut has_single_node = false;
        let longest = s.max_piece_len.min(size - start);
        for len in 1..=longest {
            let Some(&id) = m.pieces.get(&text[start..start + len]) else {
                continue;
            };
            let kind = m.types[id as usize];
            if kind == PieceType::Unused {
                continue;
            }
            let score = if kind == PieceType::UserDefined {
                // User-defined symbols get a bonus so they always win.
                f64::from(len as f32 * s.max) - 0.1
            } else {
                f64::from(m.scores[id as usize])
            };
            let candidate = score + f64::from(here);
            let target = &mut best[start + len];
            if target.starts_at.is_none() || candidate > f64::from(target.score) {
                *target = Best {
                    id,
                    score: candidate as f32,
                    starts_at: Some(start),
                };
            }
            if len == mblen {
                has_single_node = true;
            }
        }
        if !has_single_node {
            let candidate = unk_score + here;
            let target = &mut best[start + mblen];
            if target.starts_at.is_none() || candidate > target.score {
                *target = Best {
                    id: m.unk_id,
                    score: candidate,
                    starts_at: Some(start),
                };
            }
        }
        start += mblen;
    }

    let mut out = Vec::new();
    let mut end = size;
    while end > 0 {
        let node = best[end];
        // Every character boundary is reached (by a piece or by the unknown
        // fallback), so a missing link can only mean a bug; stop, don't loop.
        let Some(start) = node.starts_at else { break };
        out.push(Span {
            start,
            end,
            id: node.id,
        });
        end = start;
    }
    out.reverse();
    out
}
