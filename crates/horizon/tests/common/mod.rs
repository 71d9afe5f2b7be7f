//! Hand-worked matrices shared by the integration tests.

/// p = 5, entropies [0, 0, a, a, a] with a = ln2/ln5: a quantile that lands between tied
/// values. Every intermediate value is worked out in alg_hand.rs; at the defaults N_f = 3,
/// N_b = 1, N = 3.
#[rustfmt::skip]
pub const TIED: [f32; 25] = [
    1.0, 0.0, 0.0, 0.0, 0.0, // r0: μr 0,   H 0
    0.0, 0.0, 1.0, 0.0, 0.0, // r1: μr 2,   H 0
    0.0, 0.5, 0.5, 0.0, 0.0, // r2: μr 1.5, H a  (μ stays 2: running max)
    0.0, 0.0, 0.0, 0.5, 0.5, // r3: μr 3.5, H a
    0.0, 0.0, 0.0, 0.5, 0.5, // r4: μr 3.5, H a
];
