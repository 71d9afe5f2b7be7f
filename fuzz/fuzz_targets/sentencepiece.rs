#![no_main]
//! `SentencePiece::from_bytes` of a `.model`, then encodes.

#[path = "../../crates/preprocess/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| vla_fuzz::check(entry::sentencepiece(data)));
