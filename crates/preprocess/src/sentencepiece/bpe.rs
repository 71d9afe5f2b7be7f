//! BPE segmentation as in bpe_model.cc: start from characters (user-defined
//! symbols as frozen units), repeatedly merge the adjacent pair whose joined
//! text is a vocabulary piece with the highest score, leftmost on ties.
//! The piece scores *are* the merge order; there is no separate merges list.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};

use super::normalizer::one_char_len;
use super::proto::PieceType;
use super::vocab::{Span, Vocab};

struct Symbol {
    /// Neighbours in the linked list of live symbols.
    prev: Option<usize>,
    next: Option<usize>,
    /// A user-defined symbol: never merged with a neighbour.
    freeze: bool,
    start: usize,
    /// 0 once merged into its left neighbour.
    len: usize,
}

/// A candidate merge of `left` with the symbol after it.
struct Pair {
    score: f32,
    left: usize,
    right: usize,
    /// Byte length of the merged text when queued; a mismatch later means
    /// one side has changed since and the entry is stale.
    size: usize,
}

impl Ord for Pair {
    fn cmp(&self, other: &Self) -> Ordering {
        // The reference compares floats with `<`, so -0.0 ties with 0.0
        // (trained models do give the first merge a score of -0.0).
        self.score
            .partial_cmp(&other.score)
            .unwrap_or(Ordering::Equal)
            .then_with(|| other.left.cmp(&self.left))
    }
}

impl PartialOrd for Pair {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl PartialEq for Pair {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Pair {}

pub(crate) fn encode(m: &Vocab, text: &[u8]) -> Vec<Span> {
    let mut symbols: Vec<Symbol> = Vec::with_capacity(text.len());
    let mut pos = 0;
    while pos < text.len() {
        let rest = &text[pos..];
        let (len, freeze) = match m.users.longest_prefix(rest) {
            Some(n) => (n, true),
            None => (one_char_len(rest[0]).min(rest.len()), false),
        };
        let i = symbols.len();
        symbols.push(Symbol {
            prev: i.checked_sub(1),
            next: (pos + len < text.len()).then_some(i + 1),
            freeze,
            start: pos,
            len,
        });
        pos += len;
    }

    let mut agenda = BinaryHeap::new();
    // Merged UNUSED piece -> byte length of its left part, for splitting it
    // back afterwards. Later candidates overwrite earlier ones, as in the
    // reference's `rev_merge[piece] = ...`.
    let mut rev_merge: HashMap<&[u8], usize> = HashMap::new();

    let mut add_pair = |symbols: &[Symbol],
                        agenda: &mut BinaryHeap<Pair>,
                        left: Option<usize>,
                        right: Option<usize>| {
        let (Some(l), Some(r)) = (left, right) else {
            return;
        };
        let (sl, sr) = (&symbols[l], &symbols[r]);
        if sl.freeze || sr.freeze {
            return;
        }
        let piece = &text[sl.start..sl.start + sl.len + sr.len];
        let Some(&id) = m.pieces.get(piece) else {
            return;
        };
        agenda.push(Pair {
            score: m.scores[id as usize],
            left: l,
            right: r,
            size: piece.len(),
        });
        if m.types[id as usize] == PieceType::Unused {
            rev_merge.insert(piece, sl.len);
        }
    };

    for i in 1..symbols.len() {
        add_pair(&symbols, &mut agenda, Some(i - 1), Some(i));
    }

    while let Some(top) = agenda.pop() {
        let (l, r) = (top.left, top.right);
        let (ll, rl) = (symbols[l].len, symbols[r].len);
        if ll == 0 || rl == 0 || ll + rl != top.size {
            continue;
        }
        symbols[l].len = ll + rl;
        symbols[l].next = symbols[r].next;
        if let Some(n) = symbols[r].next {
            symbols[n].prev = Some(l);
        }
        symbols[r].len = 0;
        add_pair(&symbols, &mut agenda, symbols[l].prev, Some(l));
        add_pair(&symbols, &mut agenda, Some(l), symbols[l].next);
    }

    let mut out = Vec::with_capacity(symbols.len());
    let mut index = (!symbols.is_empty()).then_some(0);
    while let Some(i) = index {
        let s = &symbols[i];
        resegment(m, text, &rev_merge, s.start, s.start + s.len, &mut out);
        index = s.next;
    }
    out
}

/// Emit `text[start..end]`, splitting UNUSED pieces back into the parts they
/// were merged from (recursively, since a part may be UNUSED too).
fn resegment(
    m: &Vocab,
    text: &[u8],
    rev_merge: &HashMap<&[u8], usize>,
    start: usize,
    end: usize,
    out: &mut Vec<Span>,
) {
    let piece = &text[start..end];
    let id = m.piece_to_id(piece);
    let split = match m.types[id as usize] {
        PieceType::Unused => rev_merge.get(piece).copied(),
        _ => None,
    };
    match split {
        // A zero or full-length split cannot come from a merge; emitting the
        // piece keeps the recursion finite whatever the model contains.
        Some(left) if left > 0 && left < piece.len() => {
            resegment(m, text, rev_merge, start, start + left, out);
            resegment(m, text, rev_merge, start + left, end, out);
        }
        _ => out.push(Span { start, end, id }),
    }
}
