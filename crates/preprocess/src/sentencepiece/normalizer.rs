//! The `normalizer_spec` step of SentencePiece encoding (normalizer.cc).
//!
//! Only ASCII space counts as whitespace here, as in the reference: under
//! PaliGemma's "identity" rule tabs, newlines and U+3000 pass through
//! untouched; a charsmap rule (e.g. `nmt_nfkc`) may map them to spaces first.

use super::charsmap::CharsMap;
use super::error::SpmError;
use super::proto::NormalizerSpec;
use super::vocab::UserSymbols;

/// U+2581 LOWER ONE EIGHTH BLOCK, SentencePiece's visible space.
pub(crate) const SPACE: &[u8] = "\u{2581}".as_bytes();

pub(crate) struct Normalizer {
    add_dummy_prefix: bool,
    remove_extra_whitespaces: bool,
    escape_whitespaces: bool,
    /// From the trainer spec: the dummy space goes after the text instead.
    treat_whitespace_as_suffix: bool,
    /// None for the identity rule (an empty charsmap).
    charsmap: Option<CharsMap>,
}

/// Length of the UTF-8 sequence that starts with `b` (string_util::OneCharLen):
/// decided by the lead byte alone, as the reference does.
pub(crate) fn one_char_len(b: u8) -> usize {
    const LEN: [usize; 16] = [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 3, 4];
    LEN[usize::from(b >> 4)]
}

impl Normalizer {
    pub(crate) fn new(
        spec: &NormalizerSpec,
        treat_whitespace_as_suffix: bool,
    ) -> Result<Self, SpmError> {
        let charsmap = match spec.precompiled_charsmap.as_slice() {
            [] => None,
            blob => Some(CharsMap::parse(blob)?),
        };
        Ok(Self {
            add_dummy_prefix: spec.add_dummy_prefix,
            remove_extra_whitespaces: spec.remove_extra_whitespaces,
            escape_whitespaces: spec.escape_whitespaces,
            treat_whitespace_as_suffix,
            charsmap,
        })
    }

    fn space(&self) -> &'static [u8] {
        if self.escape_whitespaces {
            SPACE
        } else {
            b" "
        }
    }

    /// Next unit of a non-empty `input` (NormalizePrefix): a user-defined
    /// symbol as is, else the longest charsmap rule, else one character.
    /// Returns (bytes consumed, normalized bytes).
    fn unit<'a>(&'a self, input: &'a [u8], users: &UserSymbols) -> (usize, &'a [u8]) {
        if let Some(n) = users.longest_prefix(input) {
            return (n, &input[..n]);
        }
        if let Some(m) = self.charsmap.as_ref().and_then(|c| c.longest_match(input)) {
            return m;
        }
        let n = one_char_len(input[0]).min(input.len());
        (n, &input[..n])
    }

    /// Normalized bytes of `input`. User-defined symbols are copied as one
    /// unit, so whitespace trimming never cuts into them.
    pub(crate) fn normalize(&self, input: &str, users: &UserSymbols) -> Vec<u8> {
        let mut input = input.as_bytes();
        let mut out = Vec::with_capacity(input.len() * 3);

        if self.remove_extra_whitespaces {
            // Leading units that are exactly one space go.
            while !input.is_empty() {
                let (n, sp) = self.unit(input, users);
                if sp != b" " {
                    break;
                }
                input = &input[n..];
            }
        }
        if input.is_empty() {
            return out;
        }

        if !self.treat_whitespace_as_suffix && self.add_dummy_prefix {
            out.extend_from_slice(self.space());
        }

        let mut is_prev_space = self.remove_extra_whitespaces;
        while !input.is_empty() {
            let (n, mut sp) = self.unit(input, users);
            // Collapse runs: drop leading spaces of a unit that follows a space.
            if is_prev_space {
                while let Some(rest) = sp.strip_prefix(b" ") {
                    sp = rest;
                }
            }
            if !sp.is_empty() {
                for &b in sp {
                    if self.escape_whitespaces && b == b' ' {
                        out.extend_from_slice(SPACE);
                    } else {
                        out.push(b);
                    }
                }
                is_prev_space = sp.ends_with(b" ");
            }
            input = &input[n..];
            if !self.remove_extra_whitespaces {
                is_prev_space = false;
            }
        }

        if self.remove_extra_whitespaces {
            let space = self.space();
            while out.ends_with(space) {
                out.truncate(out.len() - space.len());
            }
        }

        if self.treat_whitespace_as_suffix && self.add_dummy_prefix {
            out.extend_from_slice(self.space());
        }
        out
    }
}
