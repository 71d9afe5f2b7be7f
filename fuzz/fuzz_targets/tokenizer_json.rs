#![no_main]
//! `PromptTokenizer::from_file` of a tokenizer.json, then one encode.

#[path = "../../crates/preprocess/tests/fuzz/entry.rs"]
mod entry;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = vla_fuzz::scratch("tokenizer", &[]).join("tokenizer.json");
    std::fs::write(&path, data).expect("write the case");
    vla_fuzz::check(entry::prompt_tokenizer(&path));
});
