//! Bad input is reported as a typed error with an actionable message, never a panic.

use autohorizon::{
    autohorizon_from_capture, autohorizon_from_matrix, AutoHorizonConfig, CaptureShape,
    HorizonError, WeightLocation,
};

fn ok_matrix(p: usize) -> Vec<f32> {
    vec![1.0; p * p]
}

#[test]
fn p_below_two_is_rejected() {
    let c = AutoHorizonConfig::default();
    assert_eq!(
        autohorizon_from_matrix(&[1.0], 1, &c),
        Err(HorizonError::HorizonTooShort { p: 1 })
    );
    assert_eq!(
        autohorizon_from_matrix(&[], 0, &c),
        Err(HorizonError::HorizonTooShort { p: 0 })
    );
    let shape = CaptureShape {
        layers: 1,
        heads: 1,
        actions: 1,
        keys: 3,
    };
    assert_eq!(
        autohorizon_from_capture(&[1.0; 3], shape, &c),
        Err(HorizonError::HorizonTooShort { p: 1 })
    );
}

#[test]
fn wrong_shapes_are_rejected() {
    let c = AutoHorizonConfig::default();
    let err = autohorizon_from_matrix(&[1.0; 8], 3, &c).unwrap_err();
    assert_eq!(
        err,
        HorizonError::MatrixLengthMismatch {
            p: 3,
            expected: 9,
            actual: 8
        }
    );
    assert!(err.to_string().contains("3x3"));

    let shape = CaptureShape {
        layers: 2,
        heads: 2,
        actions: 3,
        keys: 5,
    };
    let err = autohorizon_from_capture(&[1.0; 59], shape, &c).unwrap_err();
    assert!(matches!(
        err,
        HorizonError::CaptureLengthMismatch {
            expected: 60,
            actual: 59,
            ..
        }
    ));
    assert!(err.to_string().contains("needs 60"));

    let few_keys = CaptureShape {
        layers: 1,
        heads: 1,
        actions: 3,
        keys: 2,
    };
    assert_eq!(
        autohorizon_from_capture(&[1.0; 6], few_keys, &c),
        Err(HorizonError::TooFewKeys {
            actions: 3,
            keys: 2
        })
    );
    let no_heads = CaptureShape {
        layers: 1,
        heads: 0,
        actions: 3,
        keys: 3,
    };
    assert_eq!(
        autohorizon_from_capture(&[], no_heads, &c),
        Err(HorizonError::EmptyCapture {
            layers: 1,
            heads: 0
        })
    );
    let huge = CaptureShape {
        layers: usize::MAX,
        heads: 2,
        actions: 2,
        keys: 2,
    };
    assert!(matches!(
        autohorizon_from_capture(&[], huge, &c),
        Err(HorizonError::CaptureTooLarge { .. })
    ));
}

#[test]
fn non_finite_and_negative_weights_name_their_location() {
    let c = AutoHorizonConfig::default();
    // capture (1 layer, 2 heads, p = 2, keys = 3): head 1, query 0, key 2 is NaN.
    let shape = CaptureShape {
        layers: 1,
        heads: 2,
        actions: 2,
        keys: 3,
    };
    let mut cap = vec![0.5f32; 12];
    // index ((layer·heads + head)·p + query)·keys + key = ((0·2+1)·2+0)·3 + 2 = 8
    cap[8] = f32::NAN;
    let err = autohorizon_from_capture(&cap, shape, &c).unwrap_err();
    assert!(matches!(
        err,
        HorizonError::NonFiniteWeight {
            location: WeightLocation::Capture {
                layer: 0,
                head: 1,
                query: 0,
                key: 2
            },
            ..
        }
    ));
    assert!(err
        .to_string()
        .contains("layer 0, head 1, action query 0, key 2"));

    // A NaN among the prefix (vision/language) keys is not part of S and is ignored.
    let mut cap = vec![0.5f32; 12];
    cap[0] = f32::NAN;
    assert!(autohorizon_from_capture(&cap, shape, &c).is_ok());

    let mut m = ok_matrix(3);
    m[5] = f32::INFINITY;
    assert!(matches!(
        autohorizon_from_matrix(&m, 3, &c),
        Err(HorizonError::NonFiniteWeight {
            location: WeightLocation::Matrix { row: 1, col: 2 },
            ..
        })
    ));
    let mut m = ok_matrix(3);
    m[7] = -0.1;
    let err = autohorizon_from_matrix(&m, 3, &c).unwrap_err();
    assert!(matches!(
        err,
        HorizonError::NegativeWeight {
            location: WeightLocation::Matrix { row: 2, col: 1 },
            ..
        }
    ));
    assert!(err.to_string().contains("logits"));
}

#[test]
fn zero_row_sum_names_the_row() {
    let c = AutoHorizonConfig::default();
    let mut m = ok_matrix(3);
    m[3..6].fill(0.0);
    assert_eq!(
        autohorizon_from_matrix(&m, 3, &c),
        Err(HorizonError::ZeroRowSum { row: 1 })
    );
    // In a capture the sum is over the action keys only: a row whose mass is all
    // on prefix keys is a zero row of S.
    let shape = CaptureShape {
        layers: 1,
        heads: 1,
        actions: 2,
        keys: 4,
    };
    let cap = [1.0, 1.0, 0.5, 0.5, /* query 1: */ 1.0, 1.0, 0.0, 0.0];
    assert_eq!(
        autohorizon_from_capture(&cap, shape, &c),
        Err(HorizonError::ZeroRowSum { row: 1 })
    );
}

#[test]
fn config_out_of_range_is_rejected() {
    let m = ok_matrix(3);
    for q in [-0.1, 1.1, f64::NAN] {
        let c = AutoHorizonConfig {
            quantile: q,
            ..AutoHorizonConfig::default()
        };
        assert!(matches!(
            autohorizon_from_matrix(&m, 3, &c),
            Err(HorizonError::QuantileOutOfRange { .. })
        ));
    }
    for q in [0.0, 1.0] {
        let c = AutoHorizonConfig {
            quantile: q,
            ..AutoHorizonConfig::default()
        };
        assert!(
            autohorizon_from_matrix(&m, 3, &c).is_ok(),
            "q = {q} is allowed"
        );
    }
    let c = AutoHorizonConfig {
        threshold: f64::NAN,
        ..AutoHorizonConfig::default()
    };
    assert!(matches!(
        autohorizon_from_matrix(&m, 3, &c),
        Err(HorizonError::NonFiniteThreshold { .. })
    ));
}
