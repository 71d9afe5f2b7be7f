//! The `vla` Python module: the engine as a Python object. Numpy in, numpy out, the GIL
//! released while a chunk is computed, the engine's one-line messages as `vla.VlaError`.
//!
//! Everything here is conversion: the loading path is `vla infer`'s (`vla_hub`), the chunk is
//! `vla_robot::RobotPolicy`'s, the raw path is `Network::load_inputs` + `sample_chunks`, the
//! decision is the `autohorizon` crate's — so a Python caller gets what the command line gets.

mod arrays;
mod chunk;
mod engine;
mod error;
mod horizon;
mod policy;

use pyo3::prelude::*;

/// The `vla` module.
#[pymodule]
fn vla(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // A mistyped kernel cap must not silently run the fastest kernels instead (as `vla`).
    if let Err(reason) = vla_backbone::cpu_cap() {
        return Err(error::VlaError::new_err(format!("VLA_CPU: {reason}")));
    }
    // Large buffers are reused rather than zero-filled anew for every chunk, as in `vla`.
    vla_core::retain_freed_buffers();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("VlaError", m.py().get_type::<error::VlaError>())?;
    m.add_class::<policy::Policy>()?;
    m.add_class::<chunk::Chunk>()?;
    m.add_class::<chunk::Spec>()?;
    m.add_class::<horizon::Horizon>()?;
    m.add_function(wrap_pyfunction!(horizon::horizon, m)?)?;
    Ok(())
}
