//! `normalizer_spec.precompiled_charsmap`: the compiled normalization rules
//! (e.g. `nmt_nfkc`, or a custom rule TSV). Layout, from normalizer.cc:
//! `<u32 LE trie size><darts-clone double-array trie><replacement strings>`,
//! where each trie key is an input byte sequence and its value is the offset
//! of a NUL-terminated replacement string.
//!
//! The trie is read with bounds checks everywhere: the C++ reader trusts the
//! file, but a corrupt file here must give a wrong answer at worst, never a panic.

use super::error::SpmError;

/// The reference keeps only this many prefix matches per position.
const MAX_TRIE_RESULTS: usize = 32;

pub(crate) struct CharsMap {
    units: Vec<u32>,
    normalized: Vec<u8>,
}

impl CharsMap {
    pub(crate) fn parse(blob: &[u8]) -> Result<Self, SpmError> {
        let broken = |why: &str| {
            SpmError::Invalid(format!(
                "its precompiled normalization charsmap is broken ({why})"
            ))
        };
        let Some((size, rest)) = blob.split_first_chunk::<4>() else {
            return Err(broken("shorter than its header"));
        };
        let size = u32::from_le_bytes(*size) as usize;
        if size > rest.len() {
            return Err(broken("trie size does not fit the blob"));
        }
        let (trie, normalized) = rest.split_at(size);
        let units: Vec<u32> = trie
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if units.is_empty() {
            return Err(broken("empty trie"));
        }
        Ok(Self {
            units,
            normalized: normalized.to_vec(),
        })
    }

    /// The longest rule matching the start of `input`: (bytes consumed, replacement).
    pub(crate) fn longest_match(&self, input: &[u8]) -> Option<(usize, &[u8])> {
        let unit = |pos: usize| self.units.get(pos).copied();
        let offset = |u: u32| ((u >> 10) << ((u & (1 << 9)) >> 6)) as usize;
        let has_leaf = |u: u32| (u >> 8) & 1 == 1;
        let label = |u: u32| u & ((1 << 31) | 0xff);

        let mut best: Option<(usize, u32)> = None;
        let mut found = 0;
        let mut pos = offset(unit(0)?);
        for (i, &b) in input.iter().enumerate() {
            pos ^= usize::from(b);
            // Out of range only in a corrupt trie: end the walk there.
            let Some(u) = unit(pos).filter(|&u| label(u) == u32::from(b)) else {
                break;
            };
            pos ^= offset(u);
            if has_leaf(u) {
                if found < MAX_TRIE_RESULTS {
                    let Some(leaf) = unit(pos) else { break };
                    best = Some((i + 1, leaf & ((1 << 31) - 1)));
                }
                found += 1;
            }
        }
        let (len, value) = best?;
        let start = self.normalized.get(value as usize..)?;
        let end = start.iter().position(|&b| b == 0).unwrap_or(start.len());
        Some((len, &start[..end]))
    }
}
