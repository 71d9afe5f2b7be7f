//! The `normalizer_spec` step of SentencePiece encoding (normalizer.cc),
//! for models without a precompiled character map (PaliGemma's "identity").
//!
//! Only ASCII space counts as whitespace here, as in the reference: tabs,
//! newlines and U+3000 pass through untouched and are tokenized as characters.

use super::proto::NormalizerSpec;
use super::UserSymbols;

/// U+2581 LOWER ONE EIGHTH BLOCK, SentencePiece's visible space.
pub(crate) const SPACE: &[u8] = "\u{2581}".as_bytes();

pub(crate) struct Normalizer {
    add_dummy_prefix: bool,
    remove_extra_whitespaces: bool,
    escape_whitespaces: bool,
    /// From the trainer spec: the dummy space goes after the text instead.
    treat_whitespace_as_suffix: bool,
}

/// Length of the UTF-8 sequence that starts with `b` (string_util::OneCharLen):
/// decided by the lead byte alone, as the reference does.
pub(crate) fn one_char_len(b: u8) -> usize {
    const LEN: [usize; 16] = [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 3, 4];
    LEN[usize::from(b >> 4)]
}

impl Normalizer {
    pub(crate) fn new(spec: &NormalizerSpec, treat_whitespace_as_suffix: bool) -> Self {
        Self {
            add_dummy_prefix: spec.add_dummy_prefix,
            remove_extra_whitespaces: spec.remove_extra_whitespaces,
            escape_whitespaces: spec.escape_whitespaces,
            treat_whitespace_as_suffix,
        }
    }

    fn space(&self) -> &'static [u8] {
        if self.escape_whitespaces {
            SPACE
        } else {
            b" "
        }
    }

    /// Normalized bytes of `input`. User-defined symbols are copied as one
    /// unit, so whitespace trimming never cuts into them.
    pub(crate) fn normalize(&self, input: &str, users: &UserSymbols) -> Vec<u8> {
        let mut input = input.as_bytes();
        let mut out = Vec::with_capacity(input.len() * 3);
        // Next unit of the input: a user-defined symbol or one character.
        let unit = |s: &[u8]| -> usize {
            users
                .longest_prefix(s)
                .unwrap_or_else(|| one_char_len(s[0]).min(s.len()))
        };

        if self.remove_extra_whitespaces {
            // Leading units that are exactly one space go.
            while !input.is_empty() {
                let n = unit(input);
                if &input[..n] != b" " {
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
            let n = unit(input);
            let mut sp = &input[..n];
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
