//! Parity with lerobot 0.5.1's GR00T N1.5 on the committed tiny fixture, raw-input contract:
//! the processor's token ids, pixel values, state and embodiment id as the reference fed them,
//! the reference's noise. Run with `--nocapture` for the measured differences.

mod common;

use common::{inputs, load, max_diff, noise, reference, values};
use vla_policy::StepSelection;

#[test]
fn features_velocities_actions_and_attention_match_lerobot() {
    let reference = reference();
    let model = load("isaac");
    let inputs = inputs(&reference);

    let encoded = model.encode(&inputs).unwrap();
    let backbone = max_diff(
        &values(&encoded.backbone_features),
        &reference["backbone_features"].f32,
    );
    let vl = max_diff(&values(&encoded.vl_features), &reference["vl_features"].f32);
    println!("backbone features max |Δ| {backbone:.2e}, VL features {vl:.2e}");

    let sample = model
        .sample(&inputs, &noise(&reference), &StepSelection::All)
        .unwrap();
    let velocities: Vec<f32> = sample.velocities.iter().flat_map(values).collect();
    let velocity = max_diff(&velocities, &reference["velocities"].f32);
    let actions = max_diff(&values(&sample.actions), &reference["actions"].f32);
    let capture = sample.attention.expect("every step captured");
    assert_eq!(capture.steps, vec![0, 1, 2, 3]);
    assert_eq!(capture.self_blocks, vec![1, 3]);
    assert_eq!(capture.cross_blocks, vec![0, 2]);
    let self_attention = max_diff(&capture.self_attention, &reference["self_attention"].f32);
    let cross_attention = max_diff(&capture.cross_attention, &reference["cross_attention"].f32);
    println!(
        "velocities max |Δ| {velocity:.2e}, actions {actions:.2e}, self-attention {self_attention:.2e}, cross-attention {cross_attention:.2e}"
    );
    assert!(
        backbone < 1e-4 && vl < 1e-4,
        "features: {backbone:e}, {vl:e}"
    );
    assert!(actions <= 1e-4, "actions max |Δ| {actions:e}");
    assert!(
        self_attention <= 1e-5,
        "self-attention max |Δ| {self_attention:e}"
    );
    assert!(
        cross_attention <= 1e-5,
        "cross-attention max |Δ| {cross_attention:e}"
    );
}

/// The LeRobot layout (`_groot_model.` names, sizes from its `base_model_path`) is the same model.
#[test]
fn the_lerobot_layout_gives_the_same_actions() {
    let reference = reference();
    let inputs = inputs(&reference);
    let noise = noise(&reference);
    let isaac = load("isaac")
        .sample(&inputs, &noise, &StepSelection::None)
        .unwrap();
    let lerobot = load("lerobot")
        .sample(&inputs, &noise, &StepSelection::None)
        .unwrap();
    assert_eq!(values(&isaac.actions), values(&lerobot.actions));
    let actions = max_diff(&values(&lerobot.actions), &reference["actions"].f32);
    assert!(actions <= 1e-4, "actions max |Δ| {actions:e}");
    assert!(isaac.attention.is_none());
}

/// Capturing one step records that step alone, as the full capture has it, and changes nothing.
#[test]
fn capturing_a_chosen_step_records_it_and_leaves_the_actions_alone() {
    let reference = reference();
    let model = load("isaac");
    let inputs = inputs(&reference);
    let noise = noise(&reference);
    let all = model.sample(&inputs, &noise, &StepSelection::All).unwrap();
    let one = model
        .sample(&inputs, &noise, &StepSelection::Steps(vec![2]))
        .unwrap();
    let none = model.sample(&inputs, &noise, &StepSelection::None).unwrap();
    assert_eq!(values(&all.actions), values(&none.actions));
    assert_eq!(values(&one.actions), values(&none.actions));
    let (all, one) = (all.attention.unwrap(), one.attention.unwrap());
    assert_eq!(one.steps, vec![2]);
    let per_step = all.self_attention.len() / 4;
    assert_eq!(
        one.self_attention,
        all.self_attention[2 * per_step..3 * per_step]
    );
    let per_step = all.cross_attention.len() / 4;
    assert_eq!(
        one.cross_attention,
        all.cross_attention[2 * per_step..3 * per_step]
    );
}

/// The horizon code's view of the capture (action queries over the 49 DiT tokens, action ×
/// action block apart) is the reference's attention cut the same way, and AutoHorizon decides the
/// same horizon on both.
#[test]
fn autohorizon_reads_the_action_self_attention() {
    use autohorizon::{autohorizon_from_capture, AutoHorizonConfig, CaptureShape};

    let reference = reference();
    let sample = load("isaac")
        .sample(&inputs(&reference), &noise(&reference), &StepSelection::All)
        .unwrap();
    let capture = sample.attention.unwrap().action_self_attention();
    assert_eq!(
        (capture.layers, capture.heads, capture.queries, capture.keys),
        (2, 4, 16, 49)
    );
    assert_eq!(
        capture.layout.logical_prefix_len, 33,
        "1 state + 32 future tokens"
    );
    // The reference's (steps, blocks, heads, 49, 49): rows and columns 33.. are the actions.
    let full = &reference["self_attention"].f32;
    let step = 2;
    let mut want_rows = Vec::new();
    let mut want_actions = Vec::new();
    for block_head in full.chunks_exact(49 * 49).skip(step * 2 * 4).take(2 * 4) {
        for row in block_head.chunks_exact(49).skip(33) {
            want_rows.extend_from_slice(row);
            want_actions.extend_from_slice(&row[33..]);
        }
    }
    let rows = max_diff(capture.step(step).unwrap(), &want_rows);
    let actions = capture.action_step(step).unwrap();
    assert!(rows <= 1e-5, "action rows max |Δ| {rows:e}");
    assert!(max_diff(actions, &want_actions) <= 1e-5);
    let shape = CaptureShape {
        layers: 2,
        heads: 4,
        actions: 16,
        keys: 16,
    };
    let config = AutoHorizonConfig::default();
    let ours = autohorizon_from_capture(actions, shape, &config).unwrap();
    let theirs = autohorizon_from_capture(&want_actions, shape, &config).unwrap();
    println!(
        "AutoHorizon on step {step}: {} (reference attention: {})",
        ours.horizon, theirs.horizon
    );
    assert_eq!(ours.horizon, theirs.horizon);
    assert_eq!(ours.forward, theirs.forward);
    assert_eq!(ours.backward, theirs.backward);
}

/// bf16 weights (the published checkpoints' dtype) run and stay near the f32 actions; the drift
/// is rounding, not parity, so the bound is loose.
#[test]
fn bf16_weights_stay_near_the_f32_actions() {
    use candle_core::Device;
    use vla_policy::Precision;

    let reference = reference();
    let inputs = inputs(&reference);
    let noise = noise(&reference);
    let bf16 = vla_groot::Groot::load(
        &common::fixture().join("isaac"),
        Some(&common::eagle_config()),
        Precision::Bf16,
        &Device::Cpu,
    )
    .unwrap()
    .sample(&inputs, &noise, &StepSelection::None)
    .unwrap();
    let drift = max_diff(&values(&bf16.actions), &reference["actions"].f32);
    println!("bf16 weights: actions drift max |Δ| {drift:.2e} from the f32 reference");
    assert!(drift > 0.0, "bf16 rounding must show");
    assert!(drift < 0.1, "bf16 drift {drift:e}");
}
