//! The engine against lerobot 0.6.1's `PI0Pytorch.sample_actions` on checkpoints written by
//! `PI0Policy.save_pretrained` (tools/reference/make_pi0_fixtures.py), with the same inputs and
//! noise: actions within 1e-4, the action queries' attention at every step and expert layer
//! (state key included) within 1e-5.

mod common;

use candle_core::{Device, Tensor};
use common::{fixture, flat, load, reference};
use vla_core::{Precision, SampleOptions, StepSelection};
use vla_kernels::test_support::max_abs_diff;
use vla_pi0::{Pi0, RawInputs};
use vla_pi05::ActionExpert;

const ACTION_TOLERANCE: f64 = 1e-4;
const ATTENTION_TOLERANCE: f64 = 1e-5;

fn check_fixture(name: &str) {
    let (model, inputs) = load(name);
    let noise = inputs.noise.expect("fixture carries noise");
    let options = SampleOptions {
        capture: StepSelection::All,
        ..Default::default()
    };
    let sample = model
        .sample_actions(&inputs.inputs, &noise, &options)
        .expect("sampling succeeds");

    let (action_shape, expected_actions) = reference(name, "actions");
    assert_eq!(sample.actions.dims(), action_shape.as_slice());
    let action_diff = max_abs_diff("actions", &flat(&sample.actions), &expected_actions);
    println!("{name}: actions max |Δ| = {action_diff:e}");
    assert!(
        action_diff <= ACTION_TOLERANCE,
        "{name}: actions differ by {action_diff:e}"
    );

    let (attention_shape, expected_attention) = reference(name, "attention");
    let capture = sample.attention.expect("capture requested");
    assert_eq!(capture.shape().as_slice(), attention_shape.as_slice());
    let attention_diff = max_abs_diff("attention", &capture.weights, &expected_attention);
    println!("{name}: attention max |Δ| = {attention_diff:e}");
    assert!(
        attention_diff <= ATTENTION_TOLERANCE,
        "{name}: attention differs by {attention_diff:e}"
    );
    // Against lerobot's float64 run: no farther from it than lerobot's own float32 is.
    for (key, ours) in [
        ("actions", flat(&sample.actions)),
        ("attention", capture.weights.clone()),
    ] {
        let (_, f64_run) = reference(name, &format!("{key}_f64"));
        let (_, f32_run) = reference(name, key);
        let lerobot = max_abs_diff("lerobot f32 - f64", &f32_run, &f64_run);
        let engine = max_abs_diff("engine - f64", &ours, &f64_run);
        println!("{name}: {key} vs float64: engine {engine:e}, lerobot's f32 {lerobot:e}");
        let bound = lerobot
            + if key == "actions" {
                ACTION_TOLERANCE
            } else {
                ATTENTION_TOLERANCE
            };
        assert!(engine <= bound, "{name}: {key} {engine:e} from float64");
    }
    // The state key sits right after the token slots; it is read (lerobot gives it weight).
    let state_key = capture.layout.logical_prefix_len - 1;
    let keys = capture.keys;
    let state_weight: f32 = capture.weights.iter().skip(state_key).step_by(keys).sum();
    assert!(state_weight > 0.0, "{name}: the state key has no weight");
}

#[test]
fn f32_one_camera_matches_lerobot() {
    check_fixture("pi0_f32_1cam");
}

#[test]
fn f32_three_cameras_one_masked_matches_lerobot() {
    check_fixture("pi0_f32_3cam_masked");
}

/// lerobot's bf16 mode saved by `save_pretrained` (bf16 but the vision path and the norms),
/// computed here in f32 as the reference is, on the same values.
#[test]
fn bf16_two_cameras_matches_lerobot() {
    check_fixture("pi0_bf16_2cam");
}

/// Two noise rows from one encoding (the prefix and the state blocks shared by the batch)
/// give what each row gives alone, and the encoding runs once.
#[test]
fn a_batch_of_noise_shares_one_encoding() {
    let (model, inputs) = load("pi0_f32_1cam");
    let noise = inputs.noise.expect("fixture carries noise");
    let other = (noise.clone() * -0.5).unwrap();
    let batch = Tensor::cat(&[&noise, &other], 0).unwrap();
    let before = model.core().prefix_passes();
    let encoded = model.encode(&inputs.inputs).unwrap();
    let options = SampleOptions::default();
    let both = model.sample(&encoded, &batch, &options).unwrap().actions;
    let first = model.sample(&encoded, &noise, &options).unwrap().actions;
    let second = model.sample(&encoded, &other, &options).unwrap().actions;
    assert_eq!(model.core().prefix_passes(), before + 1);
    let rows = [flat(&first), flat(&second)].concat();
    let diff = max_abs_diff("batched actions", &flat(&both), &rows);
    assert!(diff <= 1e-5, "batched rows differ by {diff:e}");
}

/// The state reaches the actions (a model that dropped the state token would pass the
/// attention check on no other input).
#[test]
fn the_state_changes_the_actions() {
    let (model, inputs) = load("pi0_f32_1cam");
    let noise = inputs.noise.clone().expect("fixture carries noise");
    let options = SampleOptions::default();
    let base = model
        .sample_actions(&inputs.inputs, &noise, &options)
        .unwrap();
    let mut moved = inputs.inputs.clone();
    moved.state[0] += 1.0;
    let moved = model.sample_actions(&moved, &noise, &options).unwrap();
    let diff = max_abs_diff("actions", &flat(&base.actions), &flat(&moved.actions));
    assert!(
        diff > 1e-3,
        "moving the state moved the actions by {diff:e}"
    );
}

#[test]
fn a_state_of_the_wrong_size_or_not_finite_is_an_error() {
    let (model, inputs) = load("pi0_f32_1cam");
    let noise = inputs.noise.clone().expect("fixture carries noise");
    let options = SampleOptions::default();
    let mut short = inputs.inputs.clone();
    short.state.pop();
    let e = model.sample_actions(&short, &noise, &options).unwrap_err();
    assert!(e.to_string().contains("max_state_dim = 32"), "{e}");
    let mut nan = inputs.inputs.clone();
    nan.state[3] = f32::NAN;
    let e = model.sample_actions(&nan, &noise, &options).unwrap_err();
    assert!(e.to_string().contains("state value 3 is NaN"), "{e}");
    // The raw-inputs file must hold `state` at (1, max_state_dim).
    let e = RawInputs::load(
        &fixture("pi0_f32_1cam").join("reference.safetensors"),
        16,
        &Device::Cpu,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("state"), "{e}");
}

/// The bf16 path (bf16 weights, activations rounded to bf16 at every linear layer, f32 sums)
/// stays near the f32 path on the bf16 fixture. max |bf16 − f32| measured 2026-12-21 on an AMD
/// EPYC Zen 4 (family 25 model 17; AVX-512F, AVX512-BF16, no AMX): 2.09e-2 at VLA_CPU=scalar,
/// avx2, avx512 and avx512bf16 alike (max |action| 4.0). The bound is about 3 × that: room
/// for another summation order, not for a broken kernel (which moves actions by O(1)).
#[test]
fn bf16_path_stays_near_the_f32_path() {
    const BOUND: f64 = 0.06;
    let (f32_model, inputs) = load("pi0_bf16_2cam");
    let bf16_model = Pi0::load(
        &fixture("pi0_bf16_2cam").join("checkpoint"),
        Precision::Bf16,
        &Device::Cpu,
    )
    .expect("checkpoint loads in bf16");
    let noise = inputs.noise.clone().expect("fixture carries noise");
    let options = SampleOptions::default();
    let run = |model: &Pi0| {
        flat(
            &model
                .sample_actions(&inputs.inputs, &noise, &options)
                .unwrap()
                .actions,
        )
    };
    let drift = max_abs_diff("bf16 − f32 actions", &run(&bf16_model), &run(&f32_model));
    println!("pi0_bf16_2cam: max |bf16 − f32| = {drift:e}");
    assert!(
        drift <= BOUND,
        "bf16 drifts {drift:e} from f32 (bound {BOUND})"
    );
    assert!(drift > 0.0, "the bf16 path computed exactly the f32 path");
}
