//! msgpack + numpy codec, byte-compatible with `openpi_client.msgpack_numpy`.
//!
//! openpi packs a numpy array as a msgpack map whose keys are msgpack **bin**
//! (Python `bytes`): `{b"__ndarray__": True, b"data": <bin>, b"dtype": "<f4", b"shape": [..]}`
//! and a numpy scalar as `{b"__npgeneric__": True, b"data": <item>, b"dtype": "<f4"}`.
//! The Python side only recognises these maps when the keys are bin, so the
//! encoder always writes bin keys; the decoder accepts bin or str keys.
//!
//! The decoder is written against untrusted input: every length is checked
//! against the bytes actually present, nesting depth is bounded and nothing is
//! pre-allocated beyond what the remaining input could fill.
//!
//! The value types live in `value`, which the decoder and the encoder both
//! use; this module only gathers the public names.

mod decode;
mod encode;
mod value;

pub use decode::{decode, DecodeError, MAX_DEPTH};
pub use encode::{encode, EncodeError};
pub use value::{DKind, DType, NdArray, NpScalar, Value};
pub(crate) use vla_text::escape_controls;

#[cfg(test)]
mod tests;
