#![no_main]
//! `ModelConfig::from_json` on a checkpoint's config.json (with its "architecture" object).

#[path = "../../crates/policy/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| vla_fuzz::check(entry::config_json(data)));
