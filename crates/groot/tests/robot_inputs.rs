//! The image + prompt + state path: the camera frames, task and raw state lerobot's GR00T
//! processor started from, through `vla_preprocess::eagle`, give the processor's token ids,
//! pixel values and state — and then the reference's actions.

mod common;

use candle_core::{Device, Tensor};
use common::{fixture, load, max_diff, noise, reference, values};
use vla_core::StepSelection;
use vla_groot::GrootInputs;
use vla_preprocess::eagle::{eagle_pixel_values, groot_min_max, EagleTokenizer};
use vla_preprocess::RgbImage;

const TASK: &str = "pick up the red block";

fn frames(reference: &std::collections::HashMap<String, common::Array>) -> Vec<RgbImage> {
    (0..2)
        .map(|i| {
            let frame = &reference[&format!("frame{i}")];
            RgbImage {
                height: frame.shape[0],
                width: frame.shape[1],
                data: frame.i64.iter().map(|&v| v as u8).collect(),
            }
        })
        .collect()
}

#[test]
fn frames_task_and_state_become_the_processors_inputs_and_the_reference_actions() {
    let reference = reference();
    let model = load("isaac");
    let tokenizer = EagleTokenizer::load(fixture().join("eagle/tokenizer.json")).unwrap();
    let vision = &model.eagle_config().vision_config;

    let ids = tokenizer
        .encode_task(TASK, 2, vision.tokens_per_image())
        .unwrap();
    let want_ids: Vec<u32> = reference["input_ids"]
        .i64
        .iter()
        .map(|&i| i as u32)
        .collect();
    assert_eq!(ids, want_ids);

    let pixels = eagle_pixel_values(&frames(&reference), vision.image_size);
    let pixel_diff = max_diff(&pixels, &reference["pixel_values"].f32);
    println!("pixel values max |Δ| {pixel_diff:e}");
    assert_eq!(pixel_diff, 0.0, "the bicubic tiles are bit-exact");

    let state = groot_min_max(
        &reference["robot_state"].f32,
        &reference["state_min"].f32,
        &reference["state_max"].f32,
        model.config().action_head_cfg.max_state_dim,
    )
    .unwrap();
    let state_diff = max_diff(&state, &reference["state"].f32);
    assert!(state_diff <= 1e-7, "state max |Δ| {state_diff:e}");

    // The fixture's processor ran with embodiment tag `so100`.
    let embodiment = vla_groot::config::embodiment_id("so100").unwrap();
    assert_eq!(reference["embodiment_id"].i64, vec![embodiment as i64]);
    let inputs = GrootInputs {
        input_ids: ids,
        pixel_values: Tensor::from_vec(
            pixels,
            (2, 3, vision.image_size, vision.image_size),
            &Device::Cpu,
        )
        .unwrap(),
        state,
        embodiment,
    };
    let sample = model
        .sample(&inputs, &noise(&reference), &StepSelection::None)
        .unwrap();
    let actions = max_diff(&values(&sample.actions), &reference["actions"].f32);
    println!("actions from frames + task + state max |Δ| {actions:.2e}");
    assert!(actions <= 1e-4, "actions max |Δ| {actions:e}");
}
