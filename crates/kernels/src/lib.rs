//! The engine's CPU kernels, on plain slices and free of any tensor library.
//!
//! * [`matmul`] — `y = x·wᵀ (+ b)` with `w` in the checkpoint's (out × in) layout: dot-product
//!   tiles for few rows, the `gemm` crate's packed kernels for many, AMX tiles for bf16;
//! * [`dispatch`] — which of them this CPU runs ([`cpu`]: what it offers, capped by `VLA_CPU`);
//! * [`bf16`] — rounding activations to bf16 as torch does;
//! * [`activation`] — GELU (tanh form) and the scaled row softmax;
//! * [`attention`] — attention over several key/value blocks, computed in place;
//! * [`memory`] — keeping the large transient buffers in the process.
//!
//! The model crate (`vla-backbone`) wraps them for candle tensors; everything else reaches
//! them through it.

pub mod activation;
#[cfg(target_arch = "x86_64")]
mod amx;
pub mod attention;
pub mod bf16;
pub mod cpu;
pub mod dispatch;
pub mod matmul;
pub mod memory;
pub mod output;
// Test doubles: for the tests, examples and benches of the workspace (feature `test-support`),
// never for the engine.
#[cfg(any(test, feature = "test-support"))]
pub mod test_support;
#[cfg(any(test, feature = "test-support"))]
pub mod test_values;

pub use dispatch::Backend;
pub use output::Output;
