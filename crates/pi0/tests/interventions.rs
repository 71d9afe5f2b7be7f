//! The attention interventions on π0's expert: they edit the language keys only — the state
//! key keeps its share and the rows stay distributions.

mod common;

use common::{flat, load};
use vla_core::{Intervention, SampleOptions, StepSelection};

#[test]
fn mask_lang_zeroes_the_language_keys_and_keeps_the_state_key() {
    let (model, inputs) = load("pi0_f32_1cam");
    let noise = inputs.noise.clone().expect("fixture carries noise");
    let run = |intervention| {
        let options = SampleOptions {
            capture: StepSelection::All,
            intervention,
            ..Default::default()
        };
        model
            .sample_actions(&inputs.inputs, &noise, &options)
            .unwrap()
    };
    let plain = run(None);
    let masked = run(Some(Intervention::MaskLanguage));
    let capture = masked.attention.expect("captured");
    let layout = &capture.layout;
    let state_key = layout.logical_prefix_len - 1;
    let mut state_mass = 0.0f64;
    for row in capture.weights.chunks_exact(capture.keys) {
        assert!(layout.token_slots.clone().all(|k| row[k] == 0.0));
        let sum: f64 = row.iter().map(|&w| f64::from(w)).sum();
        assert!((sum - 1.0).abs() < 1e-5, "row sums to {sum}");
        state_mass += f64::from(row[state_key]);
    }
    assert!(state_mass > 0.0, "the state key lost its weight");
    let moved = vla_kernels::test_support::max_abs_diff(
        "actions",
        &flat(&plain.actions),
        &flat(&masked.actions),
    );
    assert!(
        moved > 1e-3,
        "masking the language moved the actions by {moved:e}"
    );
    // VAR-L at α = 1 is the unedited model, bit for bit.
    let unedited = run(Some(Intervention::VarL { alpha: 1.0 }));
    assert_eq!(flat(&unedited.actions), flat(&plain.actions));
}
