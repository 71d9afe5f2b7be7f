//! Real-time chunking on GR00T's flow (t from 0 at the noise to 1 at the actions; lerobot 0.5.1
//! has no RTC for N1.5, so there is no reference to match): the identities that hold for any
//! field. No remainder, or all-zero weights, leave the chunk bit-identical; guidance pulls the
//! delayed actions toward the remainder, so the sign of GR00T's x̂₁ = x_t + (1 − t)·v is right
//! (with the wrong sign the guided rows move away).

mod common;

use candle_core::{Device, Tensor};
use common::{inputs, load, max_diff, noise, reference, values};
use vla_core::rtc::{RtcGuide, RtcSettings, Schedule};
use vla_core::StepSelection;

fn chunk_with(rtc: Option<&RtcGuide>) -> (Vec<f32>, usize, usize) {
    let model = load("isaac");
    let reference = reference();
    let inputs = inputs(&reference);
    let noise = noise(&reference);
    let encoded = model.encode(&inputs).unwrap();
    let sample = model
        .sample_guided(&inputs, &encoded, &noise, &StepSelection::None, rtc)
        .unwrap();
    let (_, chunk, width) = sample.actions.dims3().unwrap();
    let actions = values(&sample.actions);
    assert!(actions.iter().all(|v| v.is_finite()), "non-finite action");
    (actions, chunk, width)
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn no_remainder_and_zero_weights_leave_the_chunk_bit_identical() {
    let (plain, chunk, width) = chunk_with(None);
    let remainder = Tensor::ones((chunk, width), candle_core::DType::F32, &Device::Cpu).unwrap();
    let zero_weights = RtcGuide {
        remainder,
        delay: 0,
        settings: RtcSettings {
            schedule: Schedule::Zeros,
            ..RtcSettings::default()
        },
    };
    let (guided, _, _) = chunk_with(Some(&zero_weights));
    assert_eq!(bits(&plain), bits(&guided));
}

#[test]
fn guidance_pulls_the_delayed_actions_toward_the_remainder() {
    let (plain, chunk, width) = chunk_with(None);
    let rows = chunk.min(8);
    let remainder: Vec<f32> = (0..rows * width)
        .map(|i| ((i % 5) as f32 - 2.0) * 0.4)
        .collect();
    for (delay, schedule) in [
        (1, Schedule::Zeros),
        (3, Schedule::Linear),
        (2, Schedule::Exp),
    ] {
        let rtc = RtcGuide {
            remainder: Tensor::from_vec(remainder.clone(), (rows, width), &Device::Cpu).unwrap(),
            delay,
            settings: RtcSettings {
                schedule,
                execution_horizon: rows,
                ..RtcSettings::default()
            },
        };
        let (guided, _, _) = chunk_with(Some(&rtc));
        let n = delay * width;
        let (before, after) = (
            max_diff(&plain[..n], &remainder[..n]),
            max_diff(&guided[..n], &remainder[..n]),
        );
        println!("{schedule} delay {delay}: max |x − R| plain {before:e}, guided {after:e}");
        assert!(
            after < 0.5 * before,
            "{schedule} d{delay}: {after} vs {before}"
        );
    }
}
