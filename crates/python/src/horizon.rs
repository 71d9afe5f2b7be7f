//! `vla.horizon`: AutoHorizon's decision on an attention array alone — `vla horizon`.

use autohorizon::alg::{autohorizon_from_capture, autohorizon_from_matrix, AutoHorizonConfig};
use autohorizon::attention::CaptureShape;
use autohorizon::strategy::Strategy;
use pyo3::prelude::*;

use crate::arrays;
use crate::chunk::Chunk;
use crate::error::{input_error, vla_error};

/// AutoHorizon's estimate.
#[pyclass(module = "vla", frozen, get_all)]
pub struct Horizon {
    /// The execution horizon e = min(forward, backward), 1 ≤ e ≤ p.
    pub horizon: usize,
    pub forward: usize,
    pub backward: usize,
    /// The prediction horizon p (the chunk).
    pub chunk_size: usize,
}

#[pymethods]
impl Horizon {
    fn __repr__(&self) -> String {
        format!(
            "Horizon(horizon={}, forward={}, backward={}, chunk_size={})",
            self.horizon, self.forward, self.backward, self.chunk_size
        )
    }
}

/// The execution horizon AutoHorizon (Alg. 1) reads from `attention`, as `vla horizon` does.
///
/// attention: a p×p action self-attention matrix, a (layers, heads, p, keys) capture, a
/// (steps, layers, heads, p, keys) capture with `captured_steps` naming its steps (what
/// `Chunk.attention` holds), or a `Chunk` captured with `capture=`. strategy:
/// "autohorizon[:Q:TAU[:STEP]]" (the other strategies decide on a chunk's actions: give
/// them to Policy.load). step: the denoising step to read from a 5-axis capture
/// (default: the strategy's, 2).
#[pyfunction]
#[pyo3(signature = (attention, strategy="autohorizon", step=None, captured_steps=None))]
pub fn horizon(
    py: Python<'_>,
    attention: &Bound<'_, PyAny>,
    strategy: &str,
    step: Option<usize>,
    captured_steps: Option<Vec<usize>>,
) -> PyResult<Horizon> {
    let config = match strategy.parse::<Strategy>() {
        Ok(Strategy::AutoHorizon(a)) => *a.config(),
        Ok(other) => {
            return Err(input_error(format!(
                "strategy `{other}` decides on a chunk's actions, not on attention alone; vla.horizon takes autohorizon[:Q:TAU[:STEP]]"
            )))
        }
        Err(e) => return Err(input_error(format!("strategy `{strategy}`: {e}"))),
    };
    let (array, captured_steps) = match attention.downcast::<Chunk>() {
        Ok(chunk) => {
            let chunk = chunk.get();
            match (&chunk.attention, &chunk.captured_steps) {
                (Some(a), Some(steps)) => (a.bind(py).clone().into_any(), Some(steps.clone())),
                _ => {
                    return Err(input_error(
                        "this Chunk holds no attention: infer with capture=True",
                    ))
                }
            }
        }
        Err(_) => (attention.clone(), captured_steps),
    };
    let (shape, values) = arrays::f32_values("attention", &array)?;
    let step = step.unwrap_or(config.capture_step);
    let estimate =
        py.allow_threads(|| decide(&shape, &values, captured_steps.as_deref(), step, &config));
    let estimate = estimate.map_err(vla_error)?;
    Ok(Horizon {
        horizon: estimate.horizon,
        forward: estimate.forward,
        backward: estimate.backward,
        chunk_size: estimate.prediction_horizon(),
    })
}

fn decide(
    shape: &[usize],
    values: &[f32],
    captured_steps: Option<&[usize]>,
    step: usize,
    config: &AutoHorizonConfig,
) -> anyhow::Result<autohorizon::alg::HorizonEstimate> {
    let estimate = match *shape {
        [p, q] if p == q => autohorizon_from_matrix(values, p, config)?,
        [layers, heads, p, keys] => {
            autohorizon_from_capture(values, CaptureShape { layers, heads, actions: p, keys }, config)?
        }
        [steps, layers, heads, p, keys] => {
            let Some(captured) = captured_steps else {
                anyhow::bail!("a (steps, layers, heads, p, keys) capture needs captured_steps (Chunk.captured_steps)");
            };
            if captured.len() != steps {
                anyhow::bail!("captured_steps lists {} steps but the attention holds {steps}", captured.len());
            }
            let Some(index) = captured.iter().position(|&s| s == step) else {
                anyhow::bail!("denoising step {step} was not captured (captured: {captured:?}); pass step=");
            };
            let per_step = layers * heads * p * keys;
            let one = &values[index * per_step..(index + 1) * per_step];
            autohorizon_from_capture(one, CaptureShape { layers, heads, actions: p, keys }, config)?
        }
        _ => anyhow::bail!(
            "attention has shape {shape:?}: neither a square p×p matrix nor a (layers, heads, p, keys) capture"
        ),
    };
    Ok(estimate)
}
