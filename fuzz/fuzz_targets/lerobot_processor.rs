#![no_main]
//! `Normalizer::load` of a lerobot checkpoint with the input as policy_preprocessor.json
//! (its stats files and postprocessor as committed).

#[path = "../../crates/preprocess/tests/fuzz/entry.rs"]
mod entry;

const CKPT: &str = "crates/preprocess/tests/fixtures/ckpt_lerobot_quantiles";

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let dir = vla_fuzz::scratch(
        "lerobot",
        &[
            &format!("{CKPT}/policy_postprocessor.json"),
            &format!("{CKPT}/policy_postprocessor_step_0_unnormalizer_processor.safetensors"),
            &format!("{CKPT}/policy_preprocessor_step_1_normalizer_processor.safetensors"),
        ],
    );
    std::fs::write(dir.join("policy_preprocessor.json"), data).expect("write the case");
    vla_fuzz::check(entry::normalizer(&dir));
});
