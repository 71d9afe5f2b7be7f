//! How the horizon responds to the attention structure, on synthetic
//! radial-sink matrices (strong first/last key columns, a diagonal band of
//! unit mass per row, a low plateau).
//!
//! What the paper says (§3.4): "S_t[i,j] quantifies how strongly the i-th query
//! action attends to the j-th key action, revealing how far the model
//! effectively 'looks ahead'", and the horizon is read off the soft pointer
//! μ (the expected attended key). A wider band means every action attends
//! further along the chunk, i.e. looks further ahead, so the estimated horizon
//! should grow; a narrower band should shorten it. It also says the full-chunk
//! case N_f + N_b ≥ p "typically occurs when the prediction horizon p is
//! small", and that the horizon marks the first turning point "where the
//! attention mass stops advancing" — so a band sharp enough that the pointer
//! never stalls has no turning point at all.

use autohorizon::synthetic::radial_sink;
use autohorizon::{autohorizon_from_matrix, AutoHorizonConfig};

const SINK: f64 = 0.5;
const PLATEAU: f64 = 0.01;
const WIDTHS: [f64; 6] = [2.0, 3.0, 4.0, 6.0, 8.0, 12.0];

fn horizons(p: usize) -> Vec<usize> {
    let config = AutoHorizonConfig::default();
    WIDTHS
        .iter()
        .map(|&w| {
            let m = radial_sink(p, w, SINK, PLATEAU).unwrap();
            autohorizon_from_matrix(&m, p, &config).unwrap().horizon
        })
        .collect()
}

fn assert_widening_lengthens(p: usize) -> Vec<usize> {
    let h = horizons(p);
    eprintln!("p = {p}: band widths {WIDTHS:?} -> horizons {h:?}");
    assert!(
        h.windows(2).all(|w| w[1] >= w[0]),
        "p = {p}: horizon must not shrink as the band widens over {WIDTHS:?}, got {h:?}"
    );
    assert!(
        h.last() > h.first(),
        "p = {p}: widening the band from {} to {} must lengthen the horizon, got {h:?}",
        WIDTHS[0],
        WIDTHS[WIDTHS.len() - 1]
    );
    assert!(h.iter().all(|&n| (1..=p).contains(&n)));
    h
}

#[test]
fn wider_band_gives_longer_horizon_at_p50() {
    let h = assert_widening_lengthens(50);
    // Long chunk: the horizon stays a fraction of p, as in Fig. 5 (π0.5, p = 50).
    assert!(h.iter().all(|&n| n < 50), "{h:?}");
}

#[test]
fn wider_band_gives_longer_horizon_at_p16() {
    assert_widening_lengthens(16);
}

#[test]
fn small_p_with_a_wide_band_executes_the_whole_chunk() {
    // p = 10: narrow bands give a prefix; once the band spans enough of the
    // short chunk, forward and backward coverage meet and N = p.
    let h = assert_widening_lengthens(10);
    assert!(h[0] < 10, "{h:?}");
    assert_eq!(*h.last().unwrap(), 10, "{h:?}");
}

#[test]
fn a_band_so_sharp_the_pointer_never_stalls_has_no_turning_point() {
    // band_width 0.5: each row is dominated by its own key, so μ advances by
    // well over τ = 0.3 every row, P is empty and the whole chunk is executed.
    let config = AutoHorizonConfig::default();
    for p in [10, 16, 50] {
        let m = radial_sink(p, 0.5, SINK, PLATEAU).unwrap();
        let e = autohorizon_from_matrix(&m, p, &config).unwrap();
        assert_eq!(e.forward_turning_row, None, "p = {p}");
        assert_eq!(e.horizon, p, "p = {p}");
    }
}

#[test]
fn generator_rejects_bad_parameters() {
    assert!(radial_sink(1, 2.0, SINK, PLATEAU).is_err());
    assert!(radial_sink(10, 0.0, SINK, PLATEAU).is_err());
    assert!(radial_sink(10, 2.0, -1.0, PLATEAU).is_err());
    assert!(radial_sink(10, 2.0, SINK, f64::NAN).is_err());
}

#[test]
fn generator_has_the_described_structure() {
    // Strong first/last columns, band peaked on the diagonal, plateau elsewhere.
    let p = 30;
    let m = radial_sink(p, 2.0, SINK, PLATEAU).unwrap();
    let at = |i: usize, j: usize| m[i * p + j];
    for i in 0..p {
        for j in 1..p - 1 {
            assert!(at(i, j) >= PLATEAU as f32);
            if j != i {
                // diagonal beats any other interior key of the row
                assert!(at(i, i) > at(i, j) || i == 0 || i == p - 1);
            }
        }
        assert!(at(i, 0) > SINK as f32 && at(i, p - 1) > SINK as f32);
    }
    // 18 keys off the diagonal the band is e^(−9)/Z ≈ 3e-5: only the plateau is left
    assert!((at(20, 2) - PLATEAU as f32).abs() < 1e-4);
}
