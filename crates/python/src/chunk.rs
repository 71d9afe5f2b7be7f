//! What `Policy.infer` returns (`Chunk`) and what a policy takes and gives (`Spec`).

use numpy::{PyArray2, PyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// One predicted chunk: the actions in the robot's units (the model's space for
/// `infer_raw`), the execution horizon the strategy chose, and what produced them.
#[pyclass(module = "vla", frozen)]
pub struct Chunk {
    /// float32 (chunk, action_dim); the mean over samples when the strategy drew several.
    #[pyo3(get)]
    pub actions: Py<PyArray2<f32>>,
    /// How many of the first actions to execute (1 ≤ horizon ≤ chunk).
    #[pyo3(get)]
    pub horizon: usize,
    /// The strategy that chose it, as `vla infer --strategy` spells it.
    #[pyo3(get)]
    pub strategy: String,
    /// AutoHorizon's forward and backward estimates (None for the other strategies).
    #[pyo3(get)]
    pub forward: Option<usize>,
    #[pyo3(get)]
    pub backward: Option<usize>,
    /// float32 (steps, layers, heads, chunk, keys): the action queries' attention at the
    /// captured denoising steps, when `capture` asked for it; else None.
    #[pyo3(get)]
    pub attention: Option<Py<PyArrayDyn<f32>>>,
    /// The denoising steps `attention` holds, in order (None without attention).
    #[pyo3(get)]
    pub captured_steps: Option<Vec<usize>>,
    /// Non-fatal notes from loading and preprocessing (prompt truncated, no stats, …).
    #[pyo3(get)]
    pub warnings: Vec<String>,
    pub timings_ms: Vec<(&'static str, f64)>,
}

#[pymethods]
impl Chunk {
    /// Milliseconds by phase, as `vla infer --json`'s `timings_ms`: load, then infer (frames
    /// path) or prefix and denoise (raw path), then horizon.
    #[getter]
    fn timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        for (name, ms) in &self.timings_ms {
            dict.set_item(*name, *ms)?;
        }
        Ok(dict)
    }

    /// The executed prefix, actions[:horizon].
    #[getter]
    fn executed<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.actions
            .bind(py)
            .as_any()
            .get_item(pyo3::types::PySlice::new(py, 0, self.horizon as isize, 1))
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let shape = self.actions.bind(py).shape().to_vec();
        format!(
            "Chunk(actions {}×{}, horizon {}, strategy {})",
            shape[0], shape[1], self.horizon, self.strategy
        )
    }
}

/// What a loaded policy takes and gives.
#[pyclass(module = "vla", frozen, get_all)]
#[derive(Clone)]
pub struct Spec {
    /// The model family ("π0.5", "π0", "GR00T N1.5").
    pub family: String,
    /// The checkpoint's camera feature names, in slot order (empty for a raw-only load).
    pub cameras: Vec<String>,
    /// The state length the checkpoint requires, where its stats fix it.
    pub state_dim: Option<usize>,
    /// The longest state it takes, where only a bound is known.
    pub max_state_dim: Option<usize>,
    /// The robot's action width (for a raw-only load: the model's, = action_width).
    pub action_dim: usize,
    /// The width of the model's action rows (the noise's last axis).
    pub action_width: usize,
    /// Actions per chunk (the prediction horizon p).
    pub chunk_size: usize,
    /// The side of the square frames the vision tower takes.
    pub image_size: usize,
    /// GR00T needs a frame from every camera; π0 / π0.5 mask a camera not given.
    pub every_camera_required: bool,
    /// Loaded with raw=True: only `infer_raw` runs.
    pub raw: bool,
}

#[pymethods]
impl Spec {
    pub fn __repr__(&self) -> String {
        format!(
            "Spec(family={:?}, cameras={:?}, state_dim={}, action_dim={}, chunk_size={}, raw={})",
            self.family,
            self.cameras,
            self.state_dim.map_or("None".to_string(), |n| n.to_string()),
            self.action_dim,
            self.chunk_size,
            if self.raw { "True" } else { "False" }
        )
    }
}
