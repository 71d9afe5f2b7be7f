#![no_main]
//! `WireObservation::decode` and every accessor on a peer's frame.

#[path = "../../crates/server/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| vla_fuzz::check(entry::observation(data)));
