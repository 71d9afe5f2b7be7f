//! The codec against bytes produced by the real `openpi_client.msgpack_numpy`
//! (regenerate with tools/openpi_client/make_fixtures.py).

use vla_server::codec::{decode, encode, DKind, DecodeError, Value};
use vla_server::WireObservation;

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(format!(
        "{}/tests/fixtures/{name}",
        env!("CARGO_MANIFEST_DIR")
    ))
    .expect("fixture")
}

#[test]
fn libero_observation_decodes_with_lerobot_names() {
    let obs = WireObservation::decode(&fixture("obs_libero.msgpack")).unwrap();
    let img = obs.image("observation.image").unwrap();
    assert_eq!((img.height, img.width), (4, 5));
    let want: Vec<f32> = (0..60).map(|i| (i % 256) as f32 / 255.0).collect();
    assert_eq!(img.data, want);
    // CHW 3x4x5 in the fixture -> transposed to HWC
    let wrist = obs.image("observation.wrist_image").unwrap();
    assert_eq!((wrist.height, wrist.width), (4, 5));
    let (pixel, channel) = (1, 2);
    assert_eq!(
        wrist.data[pixel * 3 + channel],
        (channel * 20 + pixel) as f32 / 255.0
    );
    let state = obs.f32_vector("observation.state").unwrap();
    assert_eq!(state.len(), 8);
    assert_eq!(state[0], -1.0);
    assert_eq!(state[7], 1.0);
    assert_eq!(obs.string("prompt").unwrap(), "pick up the red cup");
}

#[test]
fn every_client_dtype_decodes() {
    let v = decode(&fixture("dtypes.msgpack")).unwrap();
    let arr = |k: &str| match v.get(k) {
        Some(Value::NdArray(a)) => a.clone(),
        other => panic!("{k}: {other:?}"),
    };
    let f = |k: &str| arr(k).to_f64_vec().unwrap();
    assert_eq!(f("b1"), vec![1.0, 0.0, 1.0]);
    assert_eq!(f("u1"), vec![0.0, 1.0, 255.0]);
    assert_eq!(f("i1"), vec![-128.0, 0.0, 127.0]);
    assert_eq!(f("u2"), vec![0.0, 65535.0]);
    assert_eq!(f("i2"), vec![-2.0, 3.0]);
    assert_eq!(f("u4"), vec![7.0]);
    assert_eq!(f("i4"), vec![1.0, -2.0, 3.0, -4.0]);
    assert_eq!(arr("i4").shape, vec![2, 2]);
    assert_eq!(f("u8"), vec![2f64.powi(63)]);
    assert_eq!(f("i8"), vec![-(2f64.powi(40))]);
    assert_eq!(f("f2"), vec![0.5, -2.0]);
    assert_eq!(f("f4"), vec![1.5, -0.25, 3.0]);
    assert_eq!(f("f8"), vec![std::f64::consts::PI]);
    assert!(arr("f4_be").dtype.big_endian);
    assert_eq!(f("f4_be"), vec![1.5, -0.25]);
    assert_eq!(arr("f4_0d").shape, Vec::<usize>::new());
    assert_eq!(f("f4_0d"), vec![2.5]);
    assert_eq!(arr("empty").shape, vec![0, 3]);
    assert_eq!(arr("unicode").dtype.kind, DKind::Unicode);
    assert_eq!(arr("unicode").to_string_scalar().unwrap(), "héllo");
    match v.get("np_f32") {
        Some(Value::NpScalar(s)) => {
            assert_eq!(s.dtype.to_string(), "<f4");
            assert_eq!(*s.value, Value::Float(1.25));
        }
        other => panic!("np_f32: {other:?}"),
    }
    assert!(matches!(v.get("np_i64"), Some(Value::NpScalar(s)) if *s.value == Value::Int(-7)));
    assert!(matches!(v.get("np_bool"), Some(Value::NpScalar(s)) if *s.value == Value::Bool(true)));
    assert_eq!(v.get("np_str"), Some(&Value::Str("hi".into()))); // np.str_ packs as plain str
    let nested = v.get("nested").unwrap();
    assert!(matches!(
        nested.get("a").and_then(|a| a.get("b")),
        Some(Value::NdArray(_))
    ));
    assert_eq!(
        nested.get("list"),
        Some(&Value::Array(vec![
            Value::Int(1),
            Value::Int(-1),
            Value::Int(300),
            Value::Float(2.5),
            Value::Nil,
            Value::Bool(true),
            Value::Bin(vec![0, 1]),
            Value::Str("s".into()),
        ]))
    );
    // nested lookup through the observation accessors
    let obs = WireObservation::from_value(v.clone()).unwrap();
    assert_eq!(obs.f32_vector("nested.a.b").unwrap(), vec![1.0, 2.0]);
    assert_eq!(obs.string("unicode").unwrap(), "héllo");
    assert_eq!(obs.f64_scalar("np_f32").unwrap(), 1.25);
}

#[test]
fn reencoding_is_byte_identical_to_python() {
    for name in [
        "obs_libero.msgpack",
        "dtypes.msgpack",
        "reply_openpi.msgpack",
    ] {
        let bytes = fixture(name);
        let v = decode(&bytes).unwrap();
        assert_eq!(encode(&v).unwrap(), bytes, "{name}");
    }
}

#[test]
fn truncated_python_message_is_a_clean_error() {
    let err = decode(&fixture("truncated.msgpack")).unwrap_err();
    assert!(matches!(err, DecodeError::Truncated { .. }), "{err:?}");
    assert!(err.to_string().starts_with("truncated msgpack"), "{err}");
}
