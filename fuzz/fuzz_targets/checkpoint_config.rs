#![no_main]
//! `Pi05::load` of the tiny checkpoint's weights with the input as config.json.

#[path = "../../crates/policy/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let dir = vla_fuzz::scratch(
        "config",
        &["tests/fixtures/tiny_f32_1cam/checkpoint/model.safetensors"],
    );
    std::fs::write(dir.join("config.json"), data).expect("write the case");
    vla_fuzz::check(entry::load(&dir));
});
