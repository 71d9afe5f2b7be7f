//! Properties of the sampler that the reference fixtures alone do not pin down: capture is
//! read-only, interventions do what the paper's supplement defines, and several noise
//! samples share one prefix pass.

mod common;

use candle_core::{Device, Tensor};
use common::{fixture, max_abs_diff};
use vla_core::{Intervention, Precision, SampleOptions, StepSelection};
use vla_pi05::{Pi05, RawInputs, Sample};

const FIXTURE: &str = "tiny_bf16_3cam";

fn model_and_inputs() -> (Pi05, RawInputs) {
    let dir = fixture(FIXTURE);
    let model = Pi05::load(&dir.join("checkpoint"), Precision::F32, &Device::Cpu).unwrap();
    let inputs = RawInputs::load(&dir.join("reference.safetensors"), &Device::Cpu).unwrap();
    (model, inputs)
}

fn run(model: &Pi05, inputs: &RawInputs, options: SampleOptions) -> Sample {
    model
        .sample_actions(&inputs.prefix, inputs.noise.as_ref().unwrap(), &options)
        .unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn capturing_attention_leaves_actions_bit_identical() {
    let (model, inputs) = model_and_inputs();
    let plain = run(&model, &inputs, SampleOptions::default());
    let captured = run(
        &model,
        &inputs,
        SampleOptions {
            capture: StepSelection::All,
            ..Default::default()
        },
    );
    assert!(plain.attention.is_none());
    assert_eq!(
        captured.attention.as_ref().unwrap().steps,
        (0..10).collect::<Vec<_>>()
    );
    assert_eq!(values(&plain.actions), values(&captured.actions));
    // The capture's own time is accounted only where there is a capture.
    assert_eq!(plain.capture_time, std::time::Duration::ZERO);
    assert!(captured.capture_time > std::time::Duration::ZERO);
}

#[test]
fn selected_steps_are_captured_and_rows_are_distributions() {
    let (model, inputs) = model_and_inputs();
    let steps: StepSelection = "2,7".parse().unwrap();
    let sample = run(
        &model,
        &inputs,
        SampleOptions {
            capture: steps,
            ..Default::default()
        },
    );
    let capture = sample.attention.unwrap();
    assert_eq!(capture.steps, vec![2, 7]);
    assert_eq!(capture.shape(), [2, 2, 4, 10, 3 * 16 + 12 + 10]);
    // The action block kept for the horizon decision is exactly the last 10 keys of each row.
    for step in [2, 7] {
        let rows: Vec<f32> = capture
            .step(step)
            .unwrap()
            .chunks_exact(capture.keys)
            .flat_map(|r| r[60..].to_vec())
            .collect();
        assert_eq!(capture.action_step(step).unwrap(), rows.as_slice());
    }
    for row in capture.weights.chunks_exact(capture.keys) {
        let total: f32 = row.iter().sum();
        assert!((total - 1.0).abs() < 1e-5, "row sums to {total}");
        // Camera slot 2 is masked off and token slots 5.. are padding: weight exactly 0.
        assert!(row[32..48].iter().all(|&w| w == 0.0));
        assert!(row[48 + 5..60].iter().all(|&w| w == 0.0));
    }
}

#[test]
fn var_l_one_is_the_unmodified_model_bit_for_bit() {
    let (model, inputs) = model_and_inputs();
    let plain = run(&model, &inputs, SampleOptions::default());
    let var_l_one = run(
        &model,
        &inputs,
        SampleOptions {
            intervention: Some(Intervention::VarL { alpha: 1.0 }),
            ..Default::default()
        },
    );
    assert_eq!(values(&plain.actions), values(&var_l_one.actions));
}

#[test]
fn var_l_zero_equals_mask_lang_and_both_remove_language_attention() {
    let (model, inputs) = model_and_inputs();
    let options = |intervention| SampleOptions {
        intervention: Some(intervention),
        capture: StepSelection::All,
        ..Default::default()
    };
    let mask = run(&model, &inputs, options(Intervention::MaskLanguage));
    let var_l_zero = run(&model, &inputs, options(Intervention::VarL { alpha: 0.0 }));
    let plain = run(&model, &inputs, SampleOptions::default());

    let diff = max_abs_diff(&values(&mask.actions), &values(&var_l_zero.actions));
    assert!(diff <= 1e-5, "VAR-L-0 and Mask-Lang differ by {diff:e}");
    let effect = max_abs_diff(&values(&mask.actions), &values(&plain.actions));
    assert!(
        effect > 1e-3,
        "masking language had no visible effect ({effect:e})"
    );

    let capture = mask.attention.unwrap();
    let language = capture.layout.token_slots.clone();
    for row in capture.weights.chunks_exact(capture.keys) {
        assert!(row[language.clone()].iter().all(|&w| w == 0.0));
        let total: f32 = row.iter().sum();
        assert!(
            (total - 1.0).abs() < 1e-5,
            "renormalised row sums to {total}"
        );
    }
}

#[test]
fn var_l_half_keeps_half_of_the_language_mass() {
    let probs = Tensor::new(&[[[[0.1f32, 0.2, 0.3, 0.4]]]], &Device::Cpu).unwrap();
    let edited = Intervention::VarL { alpha: 0.5 }
        .apply(&probs, &(1..3))
        .unwrap();
    let edited = values(&edited);
    // Language mass 0.5 → 0.25; the other keys (0.1, 0.4) share +0.25 in proportion: ×1.5.
    let expected = [0.15, 0.1, 0.15, 0.6];
    assert!(max_abs_diff(&edited, &expected) < 1e-6, "{edited:?}");
}

#[test]
fn several_noise_samples_share_one_prefix_pass_and_match_single_runs() {
    let (model, inputs) = model_and_inputs();
    let noise = vla_core::noise::standard_normal(7, (4, 10, 32), &Device::Cpu).unwrap();
    let before = model.prefix_passes();
    let prefix = model.encode_prefix(&inputs.prefix).unwrap();
    let batch = model
        .sample(&prefix, &noise, &SampleOptions::default())
        .unwrap();
    assert_eq!(model.prefix_passes(), before + 1);
    assert_eq!(batch.actions.dims(), &[4, 10, 32]);
    for k in 0..4 {
        let single = model
            .sample(
                &prefix,
                &noise.narrow(0, k, 1).unwrap(),
                &SampleOptions::default(),
            )
            .unwrap();
        let diff = max_abs_diff(
            &values(&batch.actions.narrow(0, k, 1).unwrap()),
            &values(&single.actions),
        );
        assert!(
            diff <= 1e-5,
            "sample {k} differs from its single run by {diff:e}"
        );
    }
    assert_eq!(
        model.prefix_passes(),
        before + 1,
        "sampling must not re-run the prefix"
    );
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let (model, inputs) = model_and_inputs();
    let wrong_noise = Tensor::zeros((1, 9, 32), candle_core::DType::F32, &Device::Cpu).unwrap();
    let error = model
        .sample_actions(&inputs.prefix, &wrong_noise, &SampleOptions::default())
        .unwrap_err();
    assert_eq!(
        error.to_string(),
        "invalid input: noise has shape [1, 9, 32], expected [B, 10, 32]"
    );

    let mut bad_token = inputs.prefix.clone();
    bad_token.tokens[0] = 9999;
    let error = model.encode_prefix(&bad_token).unwrap_err();
    assert!(
        error
            .to_string()
            .contains("token 0 is id 9999, outside the vocabulary [0, 512)"),
        "{error}"
    );

    let mut nothing = inputs.prefix.clone();
    nothing.image_masks.iter_mut().for_each(|m| *m = false);
    nothing.token_mask.iter_mut().for_each(|m| *m = false);
    assert!(model
        .encode_prefix(&nothing)
        .unwrap_err()
        .to_string()
        .contains("nothing to condition on"));
}
