#![no_main]
//! `Pi05::load` of the tiny checkpoint's config.json with the input as model.safetensors
//! (header length, header JSON, shapes, dtypes, offsets).

#[path = "../../crates/policy/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let dir = vla_fuzz::scratch(
        "safetensors",
        &["tests/fixtures/tiny_f32_1cam/checkpoint/config.json"],
    );
    std::fs::write(dir.join("model.safetensors"), data).expect("write the case");
    vla_fuzz::check(entry::load(&dir));
});
