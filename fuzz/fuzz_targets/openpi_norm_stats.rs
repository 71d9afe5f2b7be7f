#![no_main]
//! `Normalizer::load` of a directory whose norm_stats.json is the input.

#[path = "../../crates/preprocess/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let dir = vla_fuzz::scratch("openpi", &[]);
    std::fs::write(dir.join("norm_stats.json"), data).expect("write the case");
    vla_fuzz::check(entry::normalizer(&dir));
});
