//! The engine against lerobot 0.6.1's `PI05Pytorch.sample_actions` on the same random
//! checkpoint, inputs and noise: actions within 1e-4, attention within 1e-5.

mod common;

use candle_core::Device;
use common::{fixture, max_abs_diff, reference_f32};
use vla_core::{Precision, SampleOptions, StepSelection};
use vla_pi05::{Pi05, RawInputs};

const ACTION_TOLERANCE: f32 = 1e-4;
const ATTENTION_TOLERANCE: f32 = 1e-5;

fn check_fixture(name: &str) {
    let device = Device::Cpu;
    let model = Pi05::load(&fixture(name).join("checkpoint"), Precision::F32, &device)
        .expect("checkpoint loads");
    let inputs = RawInputs::load(&fixture(name).join("reference.safetensors"), &device)
        .expect("inputs load");
    let noise = inputs.noise.expect("fixture carries noise");
    let options = SampleOptions {
        capture: StepSelection::All,
        ..Default::default()
    };
    let sample = model.sample_actions(&inputs.prefix, &noise, &options);
    let sample = sample.expect("sampling succeeds");

    let (action_shape, expected_actions) = reference_f32(name, "actions");
    assert_eq!(sample.actions.dims(), action_shape.as_slice());
    let actions = sample
        .actions
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let action_diff = max_abs_diff(&actions, &expected_actions);
    println!("{name}: actions max |Δ| = {action_diff:e}");
    assert!(
        action_diff <= ACTION_TOLERANCE,
        "{name}: actions differ by {action_diff:e}"
    );

    let (attention_shape, expected_attention) = reference_f32(name, "attention");
    let capture = sample.attention.expect("capture requested");
    assert_eq!(capture.shape().as_slice(), attention_shape.as_slice());
    let attention_diff = max_abs_diff(&capture.weights, &expected_attention);
    println!("{name}: attention max |Δ| = {attention_diff:e}");
    assert!(
        attention_diff <= ATTENTION_TOLERANCE,
        "{name}: attention differs by {attention_diff:e}"
    );
}

#[test]
fn tiny_f32_one_camera_matches_reference() {
    check_fixture("tiny_f32_1cam");
}

#[test]
fn tiny_bf16_three_cameras_one_masked_padded_prompt_matches_reference() {
    check_fixture("tiny_bf16_3cam");
}

#[test]
fn openpi_names_without_model_prefix_match_reference() {
    check_fixture("tiny_f32_noprefix");
}

/// Written by lerobot's own `PI05Policy.save_pretrained` with the PaliGemma embedding tied to
/// `lm_head`, as lerobot/pi05_base, lerobot ≤ 0.4.4 fine-tunes and openpi's conversions hold
/// it: `safetensors.torch.save_model` keeps only `…paligemma.lm_head.weight`.
#[test]
fn tied_embedding_saved_as_lm_head_only_matches_reference() {
    check_fixture("tiny_f32_tied_lm_head");
}
