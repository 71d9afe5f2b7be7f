//! Alg. 1 on small matrices whose every intermediate value is worked out by
//! hand in the comments. Notation: rows r0…r(p−1); μr = Σ_j j·S[i,j] (the
//! expected key before the running max); a = ln2/ln5 = 0.4306765580733931
//! (entropy of a half/half row at p = 5, normalised by ln 5).

mod common;

use autohorizon::{autohorizon_from_matrix, AutoHorizonConfig, HorizonEstimate};
use common::TIED;

fn cfg(quantile: f64, threshold: f64) -> AutoHorizonConfig {
    AutoHorizonConfig {
        quantile,
        threshold,
        ..AutoHorizonConfig::default()
    }
}

fn run(matrix: &[f32], p: usize, config: AutoHorizonConfig) -> HorizonEstimate {
    autohorizon_from_matrix(matrix, p, &config).expect("valid hand matrix")
}

fn assert_close(got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-12, "got {got:?}, want {want:?}");
    }
}

const A: f64 = 0.430_676_558_073_393_1; // ln 2 / ln 5

#[test]
fn defaults_are_the_papers() {
    let c = AutoHorizonConfig::default();
    assert_eq!((c.quantile, c.threshold, c.capture_step), (0.9, 0.3, 2));
}

#[test]
fn tied_quantile_keeps_all_rows_and_horizon_is_forward() {
    // H = [0,0,a,a,a]; sorted, virtual index 0.9·4 = 3.6 falls between two a's,
    // so Q = a and `H ≤ Q` keeps every row: R = {0,1,2,3,4}.
    // Forward μ = [0, 2, max(1.5,2)=2, 3.5, 3.5]; Δμ = [-, 2, 0, 1.5, 0]
    //   P = {i ≥ 1 : Δμ < 0.3} = {2, 4}; min(R∩P) = 2; N_f = ⌊2⌋+1 = 3.
    // Reversed rows: s0 = rev r4 = [.5,.5,0,0,0] μr .5; s1 = rev r3 (same) .5;
    //   s2 = rev r2 = [0,0,.5,.5,0] μr 2.5; s3 = rev r1 = r1, μr 2; s4 = rev r0, μr 4.
    //   μ̃ = [.5, .5, 2.5, 2.5, 4]; Δμ̃ = [-, 0, 2, 0, 1.5]; P̃ = {1, 3};
    //   R̃ = all; N_b = ⌊.5⌋+1 = 1.
    // N_f + N_b = 4 < 5 → N = N_f = 3.
    let e = run(&TIED, 5, cfg(0.9, 0.3));
    assert_close(&e.entropy, &[0.0, 0.0, A, A, A]);
    assert_eq!(e.entropy_threshold, e.entropy[2], "tie must give exactly a");
    assert_close(&e.forward_mu, &[0.0, 2.0, 2.0, 3.5, 3.5]);
    assert_close(&e.backward_mu, &[0.5, 0.5, 2.5, 2.5, 4.0]);
    assert_eq!(e.forward_turning_row, Some(2));
    assert_eq!(e.backward_turning_row, Some(1));
    assert_eq!((e.forward, e.backward, e.horizon), (3, 1, 3));
    assert_eq!(e.prediction_horizon(), 5);
}

#[test]
fn empty_forward_intersection_gives_p() {
    // Same matrix, q = 0.4: virtual index 0.4·4 = 1.6 between sorted[1] = 0 and
    // sorted[2] = a → Q = 0.6a ≈ 0.2584 (numpy: 0.25840593484403585).
    // R = {0, 1} (the H = 0 rows). Forward P = {2, 4} → R∩P = ∅ → N_f = p = 5.
    // Backward R̃ = mirror of R = {3, 4}; P̃ = {1, 3} → min = 3, μ̃[3] = 2.5 → N_b = 3.
    // N_f + N_b = 8 ≥ 5 → N = 5.
    let e = run(&TIED, 5, cfg(0.4, 0.3));
    assert!((e.entropy_threshold - 0.258_405_934_844_035_85).abs() < 1e-15);
    assert_eq!(e.forward_turning_row, None);
    assert_eq!(e.backward_turning_row, Some(3));
    assert_eq!((e.forward, e.backward, e.horizon), (5, 3, 5));
}

#[test]
fn combined_coverage_gives_full_chunk() {
    // p = 4.
    // r0 [1,0,0,0] μr 0 H 0 | r1 [0,0,1,0] μr 2 H 0 | r2 [0,0,1,0] μr 2 H 0
    // r3 [¼,¼,¼,¼] μr 1.5, H = ln4/ln4 = 1.
    // sorted H [0,0,0,1]; 0.9·3 = 2.7 → Q = 0 + 0.7·1 = 0.7 → R = {0,1,2}.
    // μ = [0,2,2,2]; Δμ = [-,2,0,0]; P = {2,3}; R∩P = {2} → N_f = ⌊2⌋+1 = 3.
    // Reversed: s0 = uniform μr 1.5; s1 = rev r2 = [0,1,0,0] μr 1; s2 = same;
    //   s3 = rev r0 = [0,0,0,1] μr 3. μ̃ = [1.5,1.5,1.5,3]; P̃ = {1,2};
    //   R̃ = mirror{0,1,2} = {1,2,3} → min = 1 → N_b = ⌊1.5⌋+1 = 2.
    // N_f + N_b = 5 ≥ 4 → N = p = 4 although N_f = 3.
    #[rustfmt::skip]
    let m = [
        1.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 1.0, 0.0,
        0.0, 0.0, 1.0, 0.0,
        0.25, 0.25, 0.25, 0.25,
    ];
    let e = run(&m, 4, cfg(0.9, 0.3));
    assert!((e.entropy_threshold - 0.7).abs() < 1e-12);
    assert_close(&e.forward_mu, &[0.0, 2.0, 2.0, 2.0]);
    assert_close(&e.backward_mu, &[1.5, 1.5, 1.5, 3.0]);
    assert_eq!((e.forward, e.backward, e.horizon), (3, 2, 4));
}

#[test]
fn high_entropy_row_is_skipped_by_the_quantile_filter() {
    // p = 5.
    // r0 [0,0,1,0,0] μr 2 H 0 | r1 uniform μr 2 H 1 | r2 [0,0,0,1,0] μr 3 H 0
    // r3 [0,0,0,1,0] μr 3 H 0 | r4 [0,0,0,0,1] μr 4 H 0
    // μ = [2,2,3,3,4]; Δμ = [-,0,1,0,1]; P = {1,3}.
    // q = 0.9: sorted H [0,0,0,0,1], 3.6 → Q = 0.6 → R = {0,2,3,4}:
    //   r1 (diffuse) is dropped, min(R∩P) = 3 → N_f = ⌊3⌋+1 = 4.
    // q = 1.0: Q = 1 → R = all → min(R∩P) = 1 → N_f = ⌊2⌋+1 = 3.
    // (Backward: s2 = rev r2 = [0,1,0,0,0] is the first stalled row, μ̃ = 1 → N_b = 2
    //  in both cases, so N = p either way: 4+2 ≥ 5 and 3+2 ≥ 5.)
    let mut m = vec![0.0f32; 25];
    m[2] = 1.0;
    m[5..10].fill(0.2);
    m[13] = 1.0;
    m[18] = 1.0;
    m[24] = 1.0;
    let filtered = run(&m, 5, cfg(0.9, 0.3));
    assert_eq!(filtered.forward_turning_row, Some(3));
    assert_eq!(
        (filtered.forward, filtered.backward, filtered.horizon),
        (4, 2, 5)
    );
    let unfiltered = run(&m, 5, cfg(1.0, 0.3));
    assert_eq!(unfiltered.forward_turning_row, Some(1));
    assert_eq!(
        (unfiltered.forward, unfiltered.backward, unfiltered.horizon),
        (3, 2, 5)
    );
}

#[test]
fn plateau_test_is_strict_and_skips_row_zero() {
    // Identity, p = 5: μ = [0,1,2,3,4], every Δμ = 1 exactly; all H = 0, Q = 0, R = all.
    let mut eye = vec![0.0f32; 25];
    (0..5).for_each(|i| eye[i * 5 + i] = 1.0);
    // τ = 0.3: no Δμ < 0.3 → R∩P = ∅ both ways → N_f = N_b = 5 → N = 5.
    let e = run(&eye, 5, cfg(0.9, 0.3));
    assert_eq!(
        (e.forward_turning_row, e.backward_turning_row),
        (None, None)
    );
    assert_eq!((e.forward, e.backward, e.horizon), (5, 5, 5));
    // τ = 1: Δμ = 1 is not < 1 → still empty → 5.
    assert_eq!(run(&eye, 5, cfg(0.9, 1.0)).horizon, 5);
    // τ = 1.5: P = {1,2,3,4}; row 0 is not a candidate (it has no Δμ), so the
    // turning row is 1, N_f = ⌊1⌋+1 = 2 (were row 0 allowed it would be ⌊0⌋+1 = 1).
    // The reversed identity is the identity → N_b = 2; 2+2 = 4 < 5 → N = 2.
    let e = run(&eye, 5, cfg(0.9, 1.5));
    assert_eq!(e.forward_turning_row, Some(1));
    assert_eq!((e.forward, e.backward, e.horizon), (2, 2, 2));
}

#[test]
fn horizon_reaches_both_ends_of_the_clamp_range() {
    // p = 4, rows [1,0,0,0],[1,0,0,0],[0,0,0,1],[0,0,0,1]; all H = 0 → R = all.
    // Forward μ = [0,0,3,3]; Δμ[1] = 0 → turning row 1 → N_f = ⌊0⌋+1 = 1 (lower end).
    // Reversed: rev rows = [1,0,0,0],[1,0,0,0],[0,0,0,1],[0,0,0,1] (same) → N_b = 1.
    // 1+1 < 4 → N = 1.
    #[rustfmt::skip]
    let low = [
        1.0, 0.0, 0.0, 0.0,
        1.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 1.0,
        0.0, 0.0, 0.0, 1.0,
    ];
    let e = run(&low, 4, cfg(0.9, 0.3));
    assert_eq!((e.forward, e.backward, e.horizon), (1, 1, 1));
    // Every row [0,0,0,1]: μ = [3,3,3,3], turning row 1 → N_f = ⌊3⌋+1 = 4 = p
    // (upper end; μ can never exceed p−1 for a normalised row).
    let mut high = [0.0f32; 16];
    (0..4).for_each(|i| high[i * 4 + 3] = 1.0);
    let e = run(&high, 4, cfg(0.9, 0.3));
    assert_eq!((e.forward, e.horizon), (4, 4));
}

#[test]
fn rows_are_normalised_before_use() {
    // TIED with row 1 scaled by 7 and row 3 by 0.001 gives the same S, so the
    // same estimate as `tied_quantile_keeps_all_rows_and_horizon_is_forward`.
    let mut m = TIED;
    m[5..10].iter_mut().for_each(|v| *v *= 7.0);
    m[15..20].iter_mut().for_each(|v| *v *= 0.001);
    let e = run(&m, 5, cfg(0.9, 0.3));
    assert_eq!((e.forward, e.backward, e.horizon), (3, 1, 3));
}
