#![no_main]
//! `decode_image` (PNG/JPEG/BMP) and the model-input resize.

#[path = "../../crates/preprocess/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    vla_fuzz::check(entry::image(vla_preprocess::decode_image(data)))
});
