use crate::codec::decode::{decode, DecodeError};
use crate::codec::encode::encode;
use crate::codec::value::{f16_to_f32, DType, NdArray, NpScalar, Value};

#[test]
fn dtype_strings_roundtrip() {
    for s in [
        "|b1", "|u1", "|i1", "<u2", "<i4", "<i8", "<f2", "<f4", "<f8", ">f4", "<U5", "|S3",
    ] {
        let d = DType::parse(s).unwrap_or_else(|| panic!("parse {s}"));
        assert_eq!(d.to_string(), s);
    }
    for s in ["", "<", "<f3", "|O8", "<c8", "<V4", "<f", "<fx", "<M8"] {
        assert!(DType::parse(s).is_none(), "{s} should be rejected");
    }
}

#[test]
fn f16_conversion() {
    assert_eq!(f16_to_f32(0x3c00), 1.0);
    assert_eq!(f16_to_f32(0xc000), -2.0);
    assert_eq!(f16_to_f32(0x3800), 0.5);
    assert!(f16_to_f32(0x7e00).is_nan());
    assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
}

#[test]
fn hostile_lengths_are_errors_not_allocations() {
    // array32 claiming 4 billion elements, 5 bytes total
    assert!(matches!(
        decode(&[0xdd, 0xff, 0xff, 0xff, 0xff]),
        Err(DecodeError::Truncated { .. })
    ));
    // bin32 claiming 4 GiB
    assert!(matches!(
        decode(&[0xc6, 0xff, 0xff, 0xff, 0xff]),
        Err(DecodeError::Truncated { .. })
    ));
    // deep nesting
    let deep = vec![0x91u8; 10_000];
    assert!(matches!(decode(&deep), Err(DecodeError::TooDeep { .. })));
    assert!(matches!(decode(&[0xc1]), Err(DecodeError::Invalid { .. })));
    assert!(matches!(
        decode(&[0xc0, 0xc0]),
        Err(DecodeError::Trailing { .. })
    ));
    assert!(matches!(decode(&[]), Err(DecodeError::Truncated { .. })));
}

#[test]
fn ndarray_size_mismatch_is_rejected() {
    let mut v = encode(&Value::NdArray(
        NdArray::from_f32(vec![2], &[1.0, 2.0]).unwrap(),
    ))
    .unwrap();
    // shape [2] -> [3]: last byte is the dim
    *v.last_mut().unwrap() = 3;
    let err = decode(&v).unwrap_err();
    assert!(
        err.to_string().contains("needs 12 data bytes, got 8"),
        "{err}"
    );
}

#[test]
fn encode_decode_roundtrip() {
    let v = Value::map([
        ("a", Value::Int(-5)),
        ("b", Value::UInt(u64::MAX)),
        ("c", Value::Float(1.5)),
        (
            "d",
            Value::Array(vec![Value::Nil, Value::Bool(false), Value::Bin(vec![1, 2])]),
        ),
        (
            "e",
            Value::NdArray(NdArray::from_u8(vec![1, 2], vec![7, 8]).unwrap()),
        ),
        (
            "f",
            Value::NpScalar(NpScalar {
                dtype: DType::F32,
                value: Box::new(Value::Float(0.5)),
            }),
        ),
    ]);
    assert_eq!(decode(&encode(&v).unwrap()).unwrap(), v);
}
