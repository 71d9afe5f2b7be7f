#![no_main]
//! The `.npy` reader of `vla horizon --attention` / `vla infer --noise` (the cli is a binary,
//! so its module is included).

#[allow(dead_code)]
#[path = "../../crates/cli/src/npy.rs"]
mod npy;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = vla_fuzz::scratch("npy", &[]).join("case.npy");
    std::fs::write(&path, data).expect("write the case");
    // the cli prints errors with `{:#}` (the whole context chain on one line)
    vla_fuzz::check(npy::read(&path).map(drop).map_err(|e| format!("{e:#}")));
});
