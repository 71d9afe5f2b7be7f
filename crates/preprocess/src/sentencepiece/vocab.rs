//! The vocabulary the segmenters read: piece tables, types, scores and the
//! user-defined symbols, apart from the loader so that `bpe` and `unigram`
//! depend on it alone.

use std::collections::{HashMap, HashSet};

use super::proto::PieceType;

/// A piece of the normalized text and its id.
pub(crate) struct Span {
    pub(crate) start: usize,
    pub(crate) end: usize,
    pub(crate) id: u32,
}

/// User-defined symbols: matched greedily (longest first) as one unit, before
/// normalization and segmentation see the text.
#[derive(Default)]
pub(crate) struct UserSymbols {
    set: HashSet<Vec<u8>>,
    /// Distinct symbol lengths, longest first.
    lens: Vec<usize>,
}

impl UserSymbols {
    pub(crate) fn insert(&mut self, s: &[u8]) {
        self.set.insert(s.to_vec());
        if !self.lens.contains(&s.len()) {
            self.lens.push(s.len());
            self.lens.sort_unstable_by(|a, b| b.cmp(a));
        }
    }

    /// Byte length of the longest user-defined symbol that `s` starts with.
    pub(crate) fn longest_prefix(&self, s: &[u8]) -> Option<usize> {
        self.lens
            .iter()
            .copied()
            .find(|&n| n <= s.len() && self.set.contains(&s[..n]))
    }
}

/// The pieces of a loaded model, as the segmenters look them up.
pub(crate) struct Vocab {
    /// NORMAL, USER_DEFINED and UNUSED pieces: what segmentation may produce.
    pub(crate) pieces: HashMap<Vec<u8>, u32>,
    /// CONTROL, UNKNOWN and BYTE pieces: looked up first by `piece_to_id`.
    pub(crate) reserved: HashMap<Vec<u8>, u32>,
    pub(crate) types: Vec<PieceType>,
    pub(crate) scores: Vec<f32>,
    pub(crate) users: UserSymbols,
    pub(crate) unk_id: u32,
}

impl Vocab {
    /// Reserved pieces first, then normal ones, else the unknown id.
    pub(crate) fn piece_to_id(&self, piece: &[u8]) -> u32 {
        self.reserved
            .get(piece)
            .or_else(|| self.pieces.get(piece))
            .copied()
            .unwrap_or(self.unk_id)
    }
}
