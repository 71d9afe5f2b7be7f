//! Chunk latency on a checkpoint and its reference inputs: prefix pass, denoising with and
//! without the attention capture, f32 and bf16 weights, in one process.
//!
//!     CARGO_TARGET_DIR=/work/targets/perf cargo bench -p vla-benches --bench chunk
//!
//! `VLA_BENCH_FIXTURE` points at a fixture directory (checkpoint/ + reference.safetensors;
//! default tests/fixtures/tiny_bf16_3cam); weights/full_random works too (set
//! `VLA_BENCH_RUNS=2`, it takes minutes). `vla bench` reports the same split with load time
//! and memory; this bench exists so `cargo bench` tracks it without the CLI.

use std::path::PathBuf;

use candle_core::Device;
use vla_benches::{report, runs, time_ms};
use vla_core::{Precision, SampleOptions, StepSelection};
use vla_pi05::{Pi05, RawInputs};

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let fixture = std::env::var("VLA_BENCH_FIXTURE")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join("tests/fixtures/tiny_bf16_3cam"));
    let device = Device::Cpu;
    let inputs = RawInputs::load(&fixture.join("reference.safetensors"), &device).expect("inputs");
    let noise = inputs.noise.clone().expect("reference inputs carry noise");
    let n_runs = runs(10);
    for precision in [Precision::F32, Precision::Bf16] {
        let model =
            Pi05::load(&fixture.join("checkpoint"), precision, &device).expect("checkpoint");
        let tag = format!(
            "{}:{precision:?}",
            fixture.file_name().unwrap().to_string_lossy()
        );
        let s = time_ms(1, n_runs, || {
            model.embed_images(&inputs.prefix).unwrap();
        });
        report(&format!("{tag} vision"), &s, "");
        let s = time_ms(1, n_runs, || {
            model.encode_prefix(&inputs.prefix).unwrap();
        });
        report(&format!("{tag} prefix (vision + LM)"), &s, "");
        let prefix = model.encode_prefix(&inputs.prefix).unwrap();
        for (name, capture) in [
            ("denoise", StepSelection::None),
            ("denoise + capture step 2", StepSelection::Steps(vec![2])),
        ] {
            let options = SampleOptions {
                num_steps: None,
                capture,
                intervention: None,
                rtc: None,
            };
            let s = time_ms(1, n_runs, || {
                model.sample(&prefix, &noise, &options).unwrap();
            });
            report(&format!("{tag} {name}"), &s, "");
        }
    }
}
