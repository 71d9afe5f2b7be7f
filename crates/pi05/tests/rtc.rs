//! Real-time chunking against lerobot 0.6.1: `PI05Pytorch.sample_actions` with an
//! `RTCProcessor` on the tiny_f32_1cam checkpoint, inputs and noise, for every case
//! `tools/reference/make_rtc_fixtures.py` wrote (schedules, delays, horizons, guidance caps,
//! short and narrow remainders). Also the identities that need no reference: no remainder or
//! all-zero weights leave the chunk bit-identical, and guidance pulls the delayed actions toward
//! the remainder.

mod common;

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use common::{fixture, max_abs_diff, read_f32};
use vla_core::rtc::{guidance_weight, prefix_weights, RtcGuide, RtcSettings, Schedule};
use vla_core::{Precision, SampleOptions};
use vla_pi05::{Pi05, RawInputs};

/// The bound on actions against lerobot (its own f32 is within 3.2e-6 of f64 here:
/// `meta.json: raw.f32_vs_f64`).
const ACTION_TOLERANCE: f32 = 1e-4;

fn rtc_dir() -> PathBuf {
    fixture("rtc")
}

/// lerobot's outputs, by `<case>.<what>` key.
struct Reference {
    path: PathBuf,
}

impl Reference {
    fn load() -> Self {
        Self {
            path: rtc_dir().join("raw.safetensors"),
        }
    }

    fn f32s(&self, key: &str) -> (Vec<usize>, Vec<f32>) {
        read_f32(&self.path, key)
    }
}

fn cases() -> Vec<serde_json::Value> {
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rtc_dir().join("meta.json")).unwrap())
            .unwrap();
    meta["raw"]["cases"].as_array().unwrap().clone()
}

fn schedule(case: &serde_json::Value) -> Schedule {
    case["schedule"].as_str().unwrap().parse().unwrap()
}

/// The model, its inputs and noise, encoded once.
struct Setup {
    model: Pi05,
    prefix: vla_pi05::PrefixCache,
    noise: Tensor,
}

fn setup() -> Setup {
    let device = Device::Cpu;
    let dir = fixture("tiny_f32_1cam");
    let model = Pi05::load(&dir.join("checkpoint"), Precision::F32, &device).unwrap();
    let inputs = RawInputs::load(&dir.join("reference.safetensors"), &device).unwrap();
    let prefix = model.encode_prefix(&inputs.prefix).unwrap();
    Setup {
        model,
        prefix,
        noise: inputs.noise.expect("fixture noise"),
    }
}

fn sample(setup: &Setup, rtc: Option<RtcGuide>) -> Vec<f32> {
    let options = SampleOptions {
        rtc,
        ..Default::default()
    };
    let sample = setup.model.sample(&setup.prefix, &setup.noise, &options);
    let actions = sample.unwrap().actions.flatten_all().unwrap();
    let actions = actions.to_vec1::<f32>().unwrap();
    assert!(actions.iter().all(|v| v.is_finite()), "non-finite action");
    actions
}

/// The guide a case describes: its remainder as lerobot got it (batch dimension dropped).
fn guide(reference: &Reference, case: &serde_json::Value) -> RtcGuide {
    let name = case["name"].as_str().unwrap();
    let (shape, values) = reference.f32s(&format!("{name}.prev_chunk_left_over"));
    let (rows, width) = match shape.as_slice() {
        [1, rows, width] | [rows, width] => (*rows, *width),
        other => panic!("{name}: remainder shape {other:?}"),
    };
    let horizon = match case["execution_horizon"].as_u64() {
        Some(h) => h as usize,
        None => case["execution_horizon_config"].as_u64().unwrap() as usize,
    };
    RtcGuide {
        remainder: Tensor::from_vec(values, (rows, width), &Device::Cpu).unwrap(),
        delay: case["inference_delay"].as_u64().unwrap() as usize,
        settings: RtcSettings {
            execution_horizon: horizon,
            schedule: schedule(case),
            max_guidance_weight: case["max_guidance_weight"].as_f64().unwrap(),
        },
    }
}

#[test]
fn every_case_matches_lerobots_sample_actions_with_rtc() {
    let setup = setup();
    let reference = Reference::load();
    let cases = cases();
    assert!(cases.len() >= 40, "{} cases", cases.len());
    let mut worst = 0f32;
    for case in &cases {
        let name = case["name"].as_str().unwrap();
        let actions = sample(&setup, Some(guide(&reference, case)));
        let (_, expected) = reference.f32s(&format!("{name}.actions"));
        let diff = max_abs_diff(&actions, &expected);
        println!("{name}: max |Δ| = {diff:e}");
        assert!(diff <= ACTION_TOLERANCE, "{name}: {diff:e}");
        worst = worst.max(diff);
    }
    println!("worst over {} cases: {worst:e}", cases.len());
}

/// The weights are lerobot's to the last bit but where torch's linspace and expm1 may round
/// differently from a formula (1 ulp: docs/rtc-lerobot.md); the guidance weight per step too.
#[test]
fn prefix_and_guidance_weights_are_lerobots() {
    let reference = Reference::load();
    for case in cases() {
        let name = case["name"].as_str().unwrap();
        let g = guide(&reference, &case);
        let rows = g.remainder.dims()[0];
        let (_, expected) = reference.f32s(&format!("{name}.prefix_weights"));
        let horizon = g.settings.execution_horizon.min(rows);
        let ours = prefix_weights(g.delay, horizon, expected.len(), g.settings.schedule);
        let diff = max_abs_diff(&ours, &expected);
        assert!(
            diff <= 2.0 * f32::EPSILON,
            "{name}: weights {ours:?} vs {expected:?}"
        );
        let (_, expected) = reference.f32s(&format!("{name}.guidance_weight"));
        let steps = expected.len();
        let beta = g.settings.max_guidance_weight as f32;
        let ours: Vec<f32> = (0..steps)
            .map(|k| {
                let time = 1.0 + k as f64 * (-1.0 / steps as f64);
                guidance_weight(1.0 - time, beta)
            })
            .collect();
        assert_eq!(ours, expected, "{name}: guidance weights");
    }
}

#[test]
fn no_remainder_and_zero_weights_leave_the_chunk_bit_identical() {
    let setup = setup();
    let reference = Reference::load();
    let plain = sample(&setup, None);
    let (_, lerobot_plain) = reference.f32s("plain.actions");
    assert!(max_abs_diff(&plain, &lerobot_plain) <= ACTION_TOLERANCE);
    // zeros at delay 0: every weight is zero.
    let case = cases()
        .into_iter()
        .find(|c| c["name"] == "zeros_d0_h5_s4")
        .expect("zeros_d0 case");
    let zero_weights = sample(&setup, Some(guide(&reference, &case)));
    assert_eq!(
        plain.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        zero_weights.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
}

/// With a delay d, the first d actions end nearer the remainder than the unguided chunk's.
#[test]
fn guidance_pulls_the_delayed_actions_toward_the_remainder() {
    let setup = setup();
    let (chunk, width) = (10, 32);
    let remainder: Vec<f32> = (0..6 * width)
        .map(|i| ((i % 7) as f32 - 3.0) * 0.5)
        .collect();
    let plain = sample(&setup, None);
    for delay in [1usize, 3, 5] {
        let rtc = RtcGuide {
            remainder: Tensor::from_vec(remainder.clone(), (6, width), &Device::Cpu).unwrap(),
            delay,
            settings: RtcSettings {
                schedule: Schedule::Zeros,
                ..RtcSettings::default()
            },
        };
        let guided = sample(&setup, Some(rtc));
        let distance = |actions: &[f32]| -> f32 {
            let n = delay * width;
            max_abs_diff(&actions[..n], &remainder[..n])
        };
        println!(
            "delay {delay}: max |x − R| over the first {delay} rows: plain {:e}, guided {:e}",
            distance(&plain),
            distance(&guided)
        );
        assert!(distance(&guided) < 0.5 * distance(&plain));
        // Rows past the delay are not guided (zeros schedule) but do move: the flow couples rows.
        assert_eq!(guided.len(), chunk * width);
    }
}

#[test]
fn bad_remainders_are_errors_naming_the_problem() {
    let setup = setup();
    let bad = |remainder: Tensor| {
        let options = SampleOptions {
            rtc: Some(RtcGuide::new(remainder, 2)),
            ..Default::default()
        };
        match setup.model.sample(&setup.prefix, &setup.noise, &options) {
            Ok(_) => panic!("accepted"),
            Err(e) => e.to_string(),
        }
    };
    let cpu = &Device::Cpu;
    let e = bad(Tensor::zeros((11, 32), candle_core::DType::F32, cpu).unwrap());
    assert!(e.contains("at most the chunk (10) rows"), "{e}");
    let e = bad(Tensor::zeros((4, 33), candle_core::DType::F32, cpu).unwrap());
    assert!(e.contains("action width (32)"), "{e}");
    let e = bad(Tensor::from_vec(vec![f32::NAN; 4], (2, 2), cpu).unwrap());
    assert!(e.contains("non-finite value at row 0, column 0"), "{e}");
    let e = bad(Tensor::zeros((1, 4, 32), candle_core::DType::F32, cpu).unwrap());
    assert!(e.contains("expected (rows, action width)"), "{e}");
}
