#![no_main]
//! `vla_server::codec::decode` (+ re-encode, decode) on a peer's frame.

#[path = "../../crates/server/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| vla_fuzz::check(entry::codec_decode(data)));
