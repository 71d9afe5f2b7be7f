//! The msgpack-numpy encoder.

use rmp::encode as enc;

use crate::codec::value::Value;

/// A value that msgpack cannot represent (a length above `u32::MAX`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot encode msgpack: {0}")]
pub struct EncodeError(pub String);

/// Encode a value the way `openpi_client.msgpack_numpy.packb` would.
pub fn encode(v: &Value) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::new();
    write_value(&mut out, v)?;
    Ok(out)
}

fn len32(n: usize) -> Result<u32, EncodeError> {
    u32::try_from(n).map_err(|_| EncodeError(format!("length {n} exceeds the msgpack limit")))
}

// Writes to a Vec<u8> cannot fail; only lengths can.
fn write_value(out: &mut Vec<u8>, v: &Value) -> Result<(), EncodeError> {
    match v {
        Value::Nil => {
            let _ = enc::write_nil(out);
        }
        Value::Bool(b) => {
            let _ = enc::write_bool(out, *b);
        }
        Value::Int(i) => {
            let _ = enc::write_sint(out, *i);
        }
        Value::UInt(u) => {
            let _ = enc::write_uint(out, *u);
        }
        Value::Float(f) => {
            let _ = enc::write_f64(out, *f);
        }
        Value::Str(s) => {
            len32(s.len())?;
            let _ = enc::write_str(out, s);
        }
        Value::Bin(b) => {
            len32(b.len())?;
            let _ = enc::write_bin(out, b);
        }
        Value::Array(a) => {
            let _ = enc::write_array_len(out, len32(a.len())?);
            for x in a {
                write_value(out, x)?;
            }
        }
        Value::Map(m) => {
            let _ = enc::write_map_len(out, len32(m.len())?);
            for (k, x) in m {
                len32(k.len())?;
                let _ = enc::write_str(out, k);
                write_value(out, x)?;
            }
        }
        Value::NdArray(a) => {
            len32(a.data.len())?;
            let _ = enc::write_map_len(out, 4);
            let _ = enc::write_bin(out, b"__ndarray__");
            let _ = enc::write_bool(out, true);
            let _ = enc::write_bin(out, b"data");
            let _ = enc::write_bin(out, &a.data);
            let _ = enc::write_bin(out, b"dtype");
            let _ = enc::write_str(out, &a.dtype.to_string());
            let _ = enc::write_bin(out, b"shape");
            let _ = enc::write_array_len(out, len32(a.shape.len())?);
            for &d in &a.shape {
                let _ = enc::write_uint(out, d as u64);
            }
        }
        Value::NpScalar(s) => {
            let _ = enc::write_map_len(out, 3);
            let _ = enc::write_bin(out, b"__npgeneric__");
            let _ = enc::write_bool(out, true);
            let _ = enc::write_bin(out, b"data");
            write_value(out, &s.value)?;
            let _ = enc::write_bin(out, b"dtype");
            let _ = enc::write_str(out, &s.dtype.to_string());
        }
    }
    Ok(())
}
