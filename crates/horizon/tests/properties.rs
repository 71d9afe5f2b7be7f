//! Property checks over seeded random matrices (deterministic: same seeds every
//! run, so a failure reproduces exactly).

use autohorizon::rng::SplitMix64;
use autohorizon::synthetic::embed_in_capture;
use autohorizon::{
    autohorizon_from_capture, autohorizon_from_matrix, AutoHorizonConfig, CaptureShape,
};

const CASES: u64 = 400;

/// A random non-negative `p×p` matrix with varied structure: some rows peaked
/// (cubed uniforms), some sparse (exact zeros), every row with positive mass.
fn random_matrix(rng: &mut SplitMix64, p: usize) -> Vec<f32> {
    let mut m = Vec::with_capacity(p * p);
    for _ in 0..p {
        let zero_rate = rng.unit_f64() * 0.6;
        let sharpness = 1 + rng.below(6) as i32;
        let mut row: Vec<f32> = (0..p)
            .map(|_| {
                if rng.unit_f64() < zero_rate {
                    0.0
                } else {
                    rng.unit_f64().powi(sharpness) as f32
                }
            })
            .collect();
        if row.iter().all(|&v| v == 0.0) {
            row[rng.below(p as u64) as usize] = 1.0;
        }
        m.extend(row);
    }
    m
}

fn random_config(rng: &mut SplitMix64) -> AutoHorizonConfig {
    AutoHorizonConfig {
        quantile: rng.unit_f64(),
        threshold: rng.unit_f64() * 1.5,
        ..AutoHorizonConfig::default()
    }
}

#[test]
fn horizon_always_lies_in_one_to_p() {
    let mut rng = SplitMix64::new(1);
    for case in 0..CASES {
        let p = 2 + rng.below(59) as usize;
        let m = random_matrix(&mut rng, p);
        let c = random_config(&mut rng);
        let e = autohorizon_from_matrix(&m, p, &c).unwrap();
        assert!(
            (1..=p).contains(&e.horizon),
            "case {case}: N = {} for p = {p}",
            e.horizon
        );
        assert!(
            (1..=p).contains(&e.forward) && (1..=p).contains(&e.backward),
            "case {case}"
        );
        // The fusion rule can only produce N_f or p.
        assert!(e.horizon == e.forward || e.horizon == p, "case {case}");
        // μ is a running maximum.
        assert!(e.forward_mu.windows(2).all(|w| w[1] >= w[0]), "case {case}");
    }
}

#[test]
fn positive_row_rescaling_does_not_change_the_horizon() {
    let mut rng = SplitMix64::new(2);
    for case in 0..CASES {
        let p = 2 + rng.below(40) as usize;
        let m = random_matrix(&mut rng, p);
        let c = random_config(&mut rng);
        let base = autohorizon_from_matrix(&m, p, &c).unwrap();

        // Reduced-matrix input: scale one row by a factor in [1e-3, 1e3].
        let row = rng.below(p as u64) as usize;
        let factor = 10f32.powf((rng.unit_f64() * 6.0 - 3.0) as f32);
        let mut scaled = m.clone();
        scaled[row * p..(row + 1) * p]
            .iter_mut()
            .for_each(|v| *v *= factor);
        let e = autohorizon_from_matrix(&scaled, p, &c).unwrap();
        assert_eq!(
            (e.horizon, e.forward, e.backward),
            (base.horizon, base.forward, base.backward),
            "case {case}: matrix row {row} × {factor}"
        );

        // Capture input: the same query row scaled in every layer and head
        // (prefix keys too — they are outside S either way).
        let (mut capture, shape) = embed_in_capture(&m, p, 2, 3, 4, case).unwrap();
        for lh in 0..shape.layers * shape.heads {
            let start = (lh * p + row) * shape.keys;
            capture[start..start + shape.keys]
                .iter_mut()
                .for_each(|v| *v *= factor);
        }
        let e = autohorizon_from_capture(&capture, shape, &c).unwrap();
        assert_eq!(
            (e.horizon, e.forward, e.backward),
            (base.horizon, base.forward, base.backward),
            "case {case}: capture row {row} × {factor}"
        );
    }
}

#[test]
fn capture_and_equivalent_reduced_matrix_agree() {
    let mut rng = SplitMix64::new(3);
    for case in 0..CASES {
        let p = 2 + rng.below(40) as usize;
        let m = random_matrix(&mut rng, p);
        let c = random_config(&mut rng);
        let layers = 1 + rng.below(4) as usize;
        let heads = 1 + rng.below(4) as usize;
        let prefix = rng.below(20) as usize;
        let (capture, shape) = embed_in_capture(&m, p, layers, heads, prefix, case).unwrap();
        let from_capture = autohorizon_from_capture(&capture, shape, &c).unwrap();
        let from_matrix = autohorizon_from_matrix(&m, p, &c).unwrap();
        assert_eq!(
            (
                from_capture.horizon,
                from_capture.forward,
                from_capture.backward
            ),
            (
                from_matrix.horizon,
                from_matrix.forward,
                from_matrix.backward
            ),
            "case {case}"
        );
    }
}

#[test]
fn capture_whose_head_mean_is_exactly_the_matrix_gives_identical_estimate() {
    // Heads differ (M+D, M−D, M+E, M−E) but their mean is exactly M: all values
    // are multiples of 1/64 below 4, so every f32/f64 sum here is exact and
    // the two paths must agree bit for bit, diagnostics included.
    let mut rng = SplitMix64::new(4);
    for case in 0..100 {
        let p = 2 + rng.below(20) as usize;
        let m: Vec<f32> = (0..p * p)
            .map(|_| (1 + rng.below(128)) as f32 / 64.0)
            .collect();
        let offset = |rng: &mut SplitMix64, base: f32| -> f32 {
            // |offset| ≤ base so every head stays non-negative.
            let steps = (base * 64.0) as u64;
            (rng.below(steps + 1) as f32) / 64.0
        };
        let d: Vec<f32> = m.iter().map(|&x| offset(&mut rng, x)).collect();
        let e: Vec<f32> = m.iter().map(|&x| offset(&mut rng, x)).collect();
        let prefix = 3;
        let shape = CaptureShape {
            layers: 2,
            heads: 2,
            actions: p,
            keys: prefix + p,
        };
        let mut capture = Vec::new();
        for head in 0..4 {
            for i in 0..p {
                capture.extend([9.0f32, 0.0, 1.5]); // prefix keys, ignored
                for j in 0..p {
                    let k = i * p + j;
                    capture.push(match head {
                        0 => m[k] + d[k],
                        1 => m[k] - d[k],
                        2 => m[k] + e[k],
                        _ => m[k] - e[k],
                    });
                }
            }
        }
        let c = random_config(&mut rng);
        assert_eq!(
            autohorizon_from_capture(&capture, shape, &c).unwrap(),
            autohorizon_from_matrix(&m, p, &c).unwrap(),
            "case {case}"
        );
    }
}
