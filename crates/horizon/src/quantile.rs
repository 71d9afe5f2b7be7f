//! The `q`-quantile used to pick the low-entropy rows.
//!
//! The paper does not say which quantile definition it uses. We reproduce
//! numpy's default, `np.quantile(x, q, method="linear")` (also PyTorch's
//! default), because the reference implementations of attention-analysis
//! papers are almost always written against numpy/torch, and a different
//! definition would move `Q_q(H)` for small `p` (e.g. `p = 10`, where only
//! ten entropies are available).

/// numpy's `method="linear"` quantile of `values` (any order).
///
/// Returns `None` for an empty slice, a `q` outside `[0, 1]`, or any NaN among
/// the values — the caller decides what error that is.
pub fn quantile_linear(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() || !(0.0..=1.0).contains(&q) || values.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();

    // numpy: virtual index = q·(n−1); previous = floor; gamma = virtual − previous.
    let virtual_index = q * (n - 1) as f64;
    let previous = virtual_index.floor();
    let gamma = virtual_index - previous;
    let lo = previous as usize;
    if lo + 1 >= n {
        // numpy clamps indexes at or above the last element to the last element.
        return Some(sorted[n - 1]);
    }
    Some(numpy_lerp(sorted[lo], sorted[lo + 1], gamma))
}

/// numpy's `_lerp`: `a + (b−a)·t`, but computed from `b` when `t ≥ 0.5`, which
/// makes the result exact at both ends (`t = 1` gives exactly `b`). Copying it
/// matters for ties: an entropy equal to the quantile must compare `≤` true.
fn numpy_lerp(a: f64, b: f64, t: f64) -> f64 {
    let diff = b - a;
    if t >= 0.5 {
        b - diff * (1.0 - t)
    } else {
        a + diff * t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Every expected value below was produced by numpy 2.4.6:
    //   python -c "import numpy as np; print(np.quantile(X, Q))"
    // and pasted as a literal; the comment shows the hand arithmetic too.

    #[test]
    fn matches_numpy_on_unsorted_input() {
        // sorted [1,2,3,5]; virtual 0.9·3 = 2.7 → 3 + 0.7·(5−3) = 4.4
        // np.quantile([3,1,2,5], 0.9) -> 4.4
        let q = quantile_linear(&[3.0, 1.0, 2.0, 5.0], 0.9).unwrap();
        assert!((q - 4.4).abs() < 1e-12, "{q}");
    }

    #[test]
    fn matches_numpy_on_five_values() {
        // sorted [0.1,0.2,0.4,0.7,0.9]; 0.9·4 = 3.6 → 0.7 + 0.6·0.2 = 0.82
        // np.quantile([0.1,0.7,0.2,0.4,0.9], 0.9) -> 0.8200000000000001
        let v = [0.1, 0.7, 0.2, 0.4, 0.9];
        assert!((quantile_linear(&v, 0.9).unwrap() - 0.82).abs() < 1e-12);
        // 0.25·4 = 1.0 → exactly the element 0.2
        // np.quantile([0.1,0.7,0.2,0.4,0.9], 0.25) -> 0.2
        assert_eq!(quantile_linear(&v, 0.25).unwrap(), 0.2);
        // 0.5·4 = 2.0 → 0.4 ; np.quantile(..., 0.5) -> 0.4
        assert_eq!(quantile_linear(&v, 0.5).unwrap(), 0.4);
        // 0.3·4 = 1.2 → 0.2 + 0.2·0.2 = 0.24
        // np.quantile([0.1,0.7,0.2,0.4,0.9], 0.3) -> 0.24
        assert!((quantile_linear(&v, 0.3).unwrap() - 0.24).abs() < 1e-12);
    }

    #[test]
    fn end_points_are_min_and_max() {
        let v = [4.0, -1.0, 2.5];
        assert_eq!(quantile_linear(&v, 0.0).unwrap(), -1.0);
        assert_eq!(quantile_linear(&v, 1.0).unwrap(), 4.0);
    }

    #[test]
    fn ties_give_exactly_the_tied_value() {
        // sorted [0,0,a,a,a]; 0.9·4 = 3.6 lands between two equal a's, so the
        // quantile must be a itself, bit for bit, for `H ≤ Q` to keep all of them.
        let a = std::f64::consts::LN_2 / 5f64.ln();
        let v = [0.0, a, 0.0, a, a];
        assert_eq!(quantile_linear(&v, 0.9).unwrap(), a);
        // 0.4·4 = 1.6 → 0 + 0.6·(a − 0) = 0.6a (numpy computes a − a·0.4)
        // a=np.log(2)/np.log(5); np.quantile([0,a,0,a,a], 0.4) -> 0.25840593484403585
        let got = quantile_linear(&v, 0.4).unwrap();
        assert!((got - 0.258_405_934_844_035_85).abs() < 1e-15, "{got}");
        // [1,1,1,2] at 0.5: 0.5·3 = 1.5 → 1 + 0.5·0 = 1 ; np.quantile([1,1,1,2],0.5) -> 1.0
        assert_eq!(quantile_linear(&[1.0, 1.0, 2.0, 1.0], 0.5).unwrap(), 1.0);
    }

    #[test]
    fn single_value_and_bad_input() {
        assert_eq!(quantile_linear(&[7.0], 0.9), Some(7.0));
        assert_eq!(quantile_linear(&[], 0.5), None);
        assert_eq!(quantile_linear(&[1.0], -0.1), None);
        assert_eq!(quantile_linear(&[1.0], 1.5), None);
        assert_eq!(quantile_linear(&[1.0], f64::NAN), None);
        assert_eq!(quantile_linear(&[1.0, f64::NAN], 0.5), None);
    }
}
