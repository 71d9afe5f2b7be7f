//! Parity and timing of a GR00T N1.5 checkpoint against a lerobot 0.5.1 reference, at any size.
//!
//! ```text
//! cargo run --release -p vla-groot --example parity -- DIR [--precision f32|bf16] [--bench RUNS]
//!     [--eagle CONFIG] [--reference FILE] [--f64-head FILE]
//! ```
//!
//! `DIR` is an Isaac-GR00T (or LeRobot) checkpoint directory; the reference defaults to
//! `DIR/reference.safetensors` and Eagle's config to `DIR/eagle/config.json` (or, where that is
//! missing, the one GR00T N1.5 ships with). Made for the full-size random checkpoint of
//! `tools/reference/groot/make_full_size.sh` (the tiny committed fixture works too:
//! `DIR=tests/fixtures/groot_tiny/isaac --reference tests/fixtures/groot_tiny/reference.safetensors
//! --eagle tests/fixtures/groot_tiny/eagle/config.json`).
//!
//! Prints max |Δ| against the reference of the backbone features, the VL features, the actions and
//! the DiT's self- and cross-attention at the reference's captured step(s), then the same for the
//! action head alone, run on the reference's VL features. With `--f64-head FILE` (written by
//! `tools/reference/groot/action_head_f64.py`: lerobot's action head in float64 on the same
//! inputs) that pass also prints max |Δ| of the engine and of the f32 reference against float64,
//! so that the reference's own rounding can be told from the engine's. With `--bench RUNS`
//! it then times one warm-up and RUNS runs of encode (backbone + VL self-attention) and of the
//! denoising steps (no capture), printing each median. Last, the peak RSS (VmHWM) over loading
//! and over what came after it (parity pass and runs; VmHWM is reset through
//! /proc/self/clear_refs after loading) — run one precision per process.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use candle_core::{Device, Tensor};
use safetensors::{Dtype, SafeTensors};
use vla_core::{Precision, StepSelection};
use vla_groot::{Groot, GrootInputs};
use vla_kernels::test_support::{try_max_abs, try_max_abs_diff};

struct Array {
    shape: Vec<usize>,
    f32: Vec<f32>,
    i64: Vec<i64>,
    /// F64 tensors only (`--f64-head`); their values rounded to f32 are in `f32` too.
    f64: Vec<f64>,
}

fn read_reference(path: &PathBuf) -> HashMap<String, Array> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = SafeTensors::deserialize(&bytes).expect("a safetensors file");
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            let data = view.data();
            let mut wide = Vec::new();
            let (f, i) = match view.dtype() {
                Dtype::F32 => (
                    data.chunks_exact(4)
                        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                        .collect(),
                    Vec::new(),
                ),
                Dtype::I64 => (
                    Vec::new(),
                    data.chunks_exact(8)
                        .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
                        .collect(),
                ),
                Dtype::U8 => (Vec::new(), data.iter().map(|&b| b as i64).collect()),
                Dtype::F64 => {
                    wide = data
                        .chunks_exact(8)
                        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                        .collect();
                    (wide.iter().map(|&x| x as f32).collect(), Vec::new())
                }
                other => panic!("{name}: unexpected dtype {other:?}"),
            };
            let array = Array {
                shape: view.shape().to_vec(),
                f32: f,
                i64: i,
                f64: wide,
            };
            (name, array)
        })
        .collect()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all()
        .unwrap()
        .to_dtype(candle_core::DType::F32)
        .unwrap()
        .to_vec1()
        .unwrap()
}

/// max |got − want| (`vla_kernels::test_support::try_max_abs_diff`), or NaN — printed as such —
/// with the reason on stderr where a value on either side is NaN or infinite or the lengths
/// differ: a fold with `f32::max` would drop a NaN and print 0.
fn max_diff(got: &[f32], want: &[f32]) -> f32 {
    max_diff_f64(got, want) as f32
}

/// [`max_diff`] in f64 (`got` and `want` widened exactly).
fn max_diff_f64<W: Copy + Into<f64>>(got: &[f32], want: &[W]) -> f64 {
    try_max_abs_diff(got, want).unwrap_or_else(|e| {
        eprintln!("comparison failed: {e}");
        f64::NAN
    })
}

/// max |v|, or NaN (see [`max_diff`]).
fn max_abs(v: &[f32]) -> f32 {
    try_max_abs(v).unwrap_or_else(|e| {
        eprintln!("max |x| failed: {e}");
        f64::NAN
    }) as f32
}

fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Resets VmHWM to the current RSS (Linux's /proc/self/clear_refs), so that a later
/// [`peak_rss_mib`] is the peak since now.
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mut dir = None;
    let mut precision = Precision::F32;
    let mut bench = 0usize;
    let mut eagle = None;
    let mut reference = None;
    let mut f64_head = None;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--precision" => {
                precision = match args.next().as_deref() {
                    Some("f32") => Precision::F32,
                    Some("bf16") => Precision::Bf16,
                    other => panic!("--precision f32|bf16, got {other:?}"),
                }
            }
            "--bench" => {
                bench = args
                    .next()
                    .and_then(|n| n.parse().ok())
                    .expect("--bench RUNS")
            }
            "--eagle" => eagle = Some(PathBuf::from(args.next().expect("--eagle CONFIG"))),
            "--reference" => {
                reference = Some(PathBuf::from(args.next().expect("--reference FILE")))
            }
            "--f64-head" => f64_head = Some(PathBuf::from(args.next().expect("--f64-head FILE"))),
            _ if dir.is_none() => dir = Some(PathBuf::from(a)),
            other => panic!("unexpected argument {other}"),
        }
    }
    let dir = dir.expect("usage: parity DIR [--precision f32|bf16] [--bench RUNS] [--eagle CONFIG] [--reference FILE] [--f64-head FILE]");
    let reference = reference.unwrap_or_else(|| dir.join("reference.safetensors"));
    let eagle = eagle.or_else(|| Some(dir.join("eagle/config.json")).filter(|p| p.is_file()));
    let device = Device::Cpu;

    let t0 = Instant::now();
    let model = Groot::load(&dir, eagle.as_deref(), precision, &device).expect("load");
    let load_s = t0.elapsed().as_secs_f64();
    let load_peak = peak_rss_mib();
    let reset = reset_peak_rss();
    let cfg = model.eagle_config();
    println!(
        "loaded {} ({precision:?}) in {load_s:.1} s; Eagle config {} (SigLIP {} x {}, Qwen3 {} wide)",
        dir.display(),
        eagle
            .as_ref()
            .map_or("GR00T N1.5's own".to_string(), |p| p.display().to_string()),
        cfg.vision_config.num_hidden_layers,
        cfg.vision_config.hidden_size,
        cfg.text_config.hidden_size,
    );

    let r = read_reference(&reference);
    let pixels = &r["pixel_values"];
    let inputs = GrootInputs {
        input_ids: r["input_ids"].i64.iter().map(|&i| i as u32).collect(),
        pixel_values: Tensor::from_vec(pixels.f32.clone(), pixels.shape.as_slice(), &device)
            .unwrap(),
        state: r["state"].f32.clone(),
        embodiment: r["embodiment_id"].i64[0] as usize,
    };
    let n = &r["noise"];
    let noise = Tensor::from_vec(n.f32.clone(), n.shape.as_slice(), &device).unwrap();
    // The reference records the attention at the steps in `capture_steps` (all 4 where absent).
    let steps: Vec<usize> = r
        .get("capture_steps")
        .map(|s| s.i64.iter().map(|&i| i as usize).collect())
        .unwrap_or_else(|| (0..model.config().action_head_cfg.num_inference_timesteps).collect());
    println!(
        "inputs: {} tokens, pixel_values {:?}, embodiment {}; capture steps {steps:?}",
        inputs.input_ids.len(),
        pixels.shape,
        inputs.embodiment
    );

    let t0 = Instant::now();
    let encoded = model.encode(&inputs).expect("encode");
    let encode_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let sample = model
        .sample_encoded(
            &inputs,
            &encoded,
            &noise,
            &StepSelection::Steps(steps.clone()),
        )
        .expect("sample");
    let denoise_s = t0.elapsed().as_secs_f64();
    let report = |name: &str, got: &[f32], key: &str| {
        if let Some(want) = r.get(key) {
            let d = max_diff(got, &want.f32);
            println!(
                "  {name:<18} max |Δ| {d:.3e}   (reference max |x| {:.3e}, {} values)",
                max_abs(&want.f32),
                want.f32.len()
            );
        }
    };
    println!(
        "parity ({precision:?}; first pass: encode {encode_s:.2} s, denoise {denoise_s:.2} s):"
    );
    report(
        "backbone features",
        &values(&encoded.backbone_features),
        "backbone_features",
    );
    report("VL features", &values(&encoded.vl_features), "vl_features");
    let velocities: Vec<f32> = sample.velocities.iter().flat_map(values).collect();
    report("velocities", &velocities, "velocities");
    report("actions", &values(&sample.actions), "actions");
    let capture = sample.attention.expect("captured");
    assert_eq!(capture.steps, steps);
    report("self-attention", &capture.self_attention, "self_attention");
    report(
        "cross-attention",
        &capture.cross_attention,
        "cross_attention",
    );

    // The DiT alone: the same steps on the reference's own VL features, so that what the backbone
    // contributed to the differences above is taken out.
    if let (Some(b), Some(v)) = (r.get("backbone_features"), r.get("vl_features")) {
        let tensor =
            |a: &Array| Tensor::from_vec(a.f32.clone(), a.shape.as_slice(), &device).unwrap();
        let reference_features = vla_groot::Encoded {
            backbone_features: tensor(b),
            vl_features: tensor(v),
        };
        let dit = model
            .sample_encoded(
                &inputs,
                &reference_features,
                &noise,
                &StepSelection::Steps(steps.clone()),
            )
            .expect("sample");
        println!("action head alone, on the reference's VL features:");
        let velocities: Vec<f32> = dit.velocities.iter().flat_map(values).collect();
        report("velocities", &velocities, "velocities");
        report("actions", &values(&dit.actions), "actions");
        let capture = dit.attention.expect("captured");
        report("self-attention", &capture.self_attention, "self_attention");
        report(
            "cross-attention",
            &capture.cross_attention,
            "cross_attention",
        );
        if let Some(path) = &f64_head {
            let h = read_reference(path);
            if let Some(s) = h.get("capture_steps") {
                let s: Vec<usize> = s.i64.iter().map(|&i| i as usize).collect();
                assert_eq!(s, steps, "{}: other capture steps", path.display());
            }
            println!(
                "action head alone against lerobot's head in float64 ({}):",
                path.display()
            );
            println!(
                "  {:<18} {:>16} {:>18} {:>18}",
                "", "|engine - f64|", "|reference - f64|", "|engine - ref|"
            );
            let three = |name: &str, got: &[f32], key: &str| {
                if let (Some(truth), Some(want)) = (h.get(key), r.get(key)) {
                    assert!(!truth.f64.is_empty(), "{key}: not F64");
                    println!(
                        "  {name:<18} {:>16.3e} {:>18.3e} {:>18.3e}",
                        max_diff_f64(got, &truth.f64),
                        max_diff_f64(&want.f32, &truth.f64),
                        max_diff(got, &want.f32)
                    );
                }
            };
            three("velocities", &velocities, "velocities");
            three("actions", &values(&dit.actions), "actions");
            three("self-attention", &capture.self_attention, "self_attention");
            three(
                "cross-attention",
                &capture.cross_attention,
                "cross_attention",
            );
            // Both runs above start from the reference's f32 VL features, which already carry its
            // f32 rounding: the engine's action head again, on float64's VL features (to f32).
            if let Some(vl) = h.get("vl_features") {
                let features = vla_groot::Encoded {
                    backbone_features: tensor(b),
                    vl_features: tensor(vl),
                };
                let own = model
                    .sample_encoded(
                        &inputs,
                        &features,
                        &noise,
                        &StepSelection::Steps(steps.clone()),
                    )
                    .expect("sample");
                println!(
                    "action head alone on float64's VL features (rounded to f32), |engine - f64|:"
                );
                let vel: Vec<f32> = own.velocities.iter().flat_map(values).collect();
                let cap = own.attention.expect("captured");
                for (name, got, key) in [
                    ("velocities", vel, "velocities"),
                    ("actions", values(&own.actions), "actions"),
                    ("self-attention", cap.self_attention, "self_attention"),
                    ("cross-attention", cap.cross_attention, "cross_attention"),
                ] {
                    println!("  {name:<18} {:>16.3e}", max_diff_f64(&got, &h[key].f64));
                }
            }
        }
    }

    if bench > 0 {
        let mut encode = Vec::new();
        let mut denoise = Vec::new();
        for run in 0..=bench {
            let t0 = Instant::now();
            let encoded = model.encode(&inputs).expect("encode");
            let e = t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let s = model
                .sample_encoded(&inputs, &encoded, &noise, &StepSelection::None)
                .expect("sample");
            let d = t0.elapsed().as_secs_f64();
            drop(s);
            println!(
                "  {} encode {e:.3} s, denoise {d:.3} s, chunk {:.3} s",
                if run == 0 { "warm-up" } else { "run    " },
                e + d
            );
            if run > 0 {
                encode.push(e);
                denoise.push(d);
            }
        }
        let chunk: Vec<f64> = encode.iter().zip(&denoise).map(|(a, b)| a + b).collect();
        println!(
            "bench ({precision:?}, {bench} runs, median): chunk {:.3} s = encode {:.3} s + denoise {:.3} s",
            median(chunk),
            median(encode),
            median(denoise)
        );
    }
    let show = |p: Option<f64>| p.map_or("?".to_string(), |p| format!("{p:.0} MiB"));
    println!(
        "peak RSS: loading {}, after loading {} ({})",
        show(load_peak),
        show(peak_rss_mib()),
        if reset {
            "VmHWM reset after loading"
        } else {
            "VmHWM could not be reset: the whole process"
        }
    );
}
