//! `vla.Policy`: a checkpoint loaded as `vla infer` loads it, one chunk per call.

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use autohorizon::strategy::{ChunkRequest, HorizonStrategy, Strategy};
use candle_core::Device;
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use vla_core::RtcSettings;
use vla_robot::{Model, Observation, Precision, PromptFormat, RobotPolicy, StepSelection};

use crate::arrays;
use crate::chunk::{Chunk, Spec};
use crate::engine::{ms, Call, Engine, Inner, Outcome};
use crate::error::{input_error, vla_error};

/// A policy checkpoint (π0.5, π0 or GR00T N1.5; its config.json says which), loaded once.
///
/// Calls may come from any thread; they run one at a time, without the GIL.
#[pyclass(module = "vla", frozen)]
pub struct Policy {
    /// Locked only with the GIL released, so a thread holding the GIL never waits on a thread
    /// that waits for the GIL.
    inner: Mutex<Inner>,
    spec: Spec,
    load_ms: f64,
}

fn parse<T: std::str::FromStr<Err = E>, E: std::fmt::Display>(
    what: &str,
    text: &str,
) -> PyResult<T> {
    text.parse()
        .map_err(|e: E| input_error(format!("{what} `{text}`: {e}")))
}

/// `capture`: False (only what the strategy reads, not returned), True (the strategy's step,
/// else AutoHorizon's default step 2), "all", "none", "0,2,9" or a list of steps.
fn capture_steps(
    capture: &Bound<'_, PyAny>,
    request: &ChunkRequest,
) -> PyResult<(StepSelection, bool)> {
    if let Ok(flag) = capture.downcast::<pyo3::types::PyBool>() {
        if !flag.is_true() {
            return Ok((StepSelection::None, false));
        }
        let step = request
            .capture_step
            .unwrap_or(autohorizon::alg::AutoHorizonConfig::DEFAULT_CAPTURE_STEP);
        return Ok((StepSelection::None.with(step), true));
    }
    if let Ok(text) = capture.extract::<String>() {
        return Ok((parse("capture", &text)?, true));
    }
    let steps: Vec<usize> = capture.extract().map_err(|_| {
        input_error("capture: give True, False, \"all\", \"none\", \"0,2,9\" or a list of steps")
    })?;
    let text = steps
        .iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(",");
    Ok((parse("capture", &text)?, true))
}

impl Policy {
    fn run<F>(&self, py: Python<'_>, call: F, return_attention: bool) -> PyResult<Chunk>
    where
        F: FnOnce(&mut Inner) -> anyhow::Result<Outcome> + Send,
    {
        let outcome = py.allow_threads(|| {
            // A panic in another call left the data as it was before that call's chunk;
            // the policy itself holds no half-written state between chunks.
            let mut inner = self
                .inner
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            call(&mut inner)
        });
        let outcome = outcome.map_err(vla_error)?;
        let chunk = &outcome.chunk;
        let actions = PyArray1::from_slice(py, &chunk.actions)
            .reshape([chunk.prediction_horizon, chunk.action_dim])?;
        let (attention, captured_steps) = match (&outcome.capture, return_attention) {
            (Some(capture), true) => (
                Some(
                    PyArray1::from_slice(py, &capture.weights)
                        .reshape(capture.shape().to_vec())?
                        .unbind(),
                ),
                Some(capture.steps.clone()),
            ),
            _ => (None, None),
        };
        let mut timings_ms = vec![("load", self.load_ms)];
        timings_ms.extend(outcome.timings_ms);
        Ok(Chunk {
            actions: actions.unbind(),
            horizon: outcome.horizon,
            strategy: outcome.strategy,
            forward: outcome.estimate.map(|e| e.0),
            backward: outcome.estimate.map(|e| e.1),
            attention,
            captured_steps,
            warnings: outcome.warnings,
            timings_ms,
        })
    }

    fn call(
        &self,
        py: Python<'_>,
        seed: Option<u64>,
        noise: Option<&Bound<'_, PyAny>>,
        rtc: Option<&Bound<'_, PyDict>>,
        capture: &Bound<'_, PyAny>,
    ) -> PyResult<(Call, bool)> {
        let request = py.allow_threads(|| {
            let inner = self
                .inner
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            inner.strategy.request()
        });
        let (capture, return_attention) = capture_steps(capture, &request)?;
        let noise = noise.map(|n| arrays::f32_values("noise", n)).transpose()?;
        let (remainder, rtc) = match rtc {
            None => (None, RtcSettings::default()),
            Some(rtc) => {
                let (shape, values, delay, settings) = arrays::rtc(rtc)?;
                (Some((shape, values, delay)), settings)
            }
        };
        Ok((
            Call {
                seed,
                noise,
                remainder,
                rtc,
                capture,
            },
            return_attention,
        ))
    }
}

#[pymethods]
impl Policy {
    /// Loads a checkpoint directory or Hugging Face hub id (`owner/name`, through the hub
    /// cache: HF_HOME, HF_TOKEN, HF_HUB_OFFLINE) the way `vla infer` does.
    ///
    /// precision: "f32" (parity with the reference), "bf16", or "auto" (bf16 where this CPU's
    /// bf16 kernels are at least as fast). strategy: as `vla infer --strategy`
    /// (autohorizon[:Q:TAU[:STEP]], static:E, random[:SEED], action-trigger:T,
    /// uncertainty:T[:K]). tokenizer, asset_id, prompt_format: as `vla infer`'s flags.
    /// raw=True loads the network alone, as `vla infer --inputs` does (no tokenizer or stats
    /// needed; only infer_raw runs); eagle_config is GR00T's Eagle 2.5 config.json for it.
    #[staticmethod]
    #[pyo3(signature = (path_or_hub_id, precision="auto", strategy="autohorizon", tokenizer=None, asset_id=None, prompt_format=None, raw=false, eagle_config=None))]
    #[allow(clippy::too_many_arguments)] // Python's keyword arguments, one per `vla infer` flag
    fn load(
        py: Python<'_>,
        path_or_hub_id: &Bound<'_, PyAny>,
        precision: &str,
        strategy: &str,
        tokenizer: Option<&Bound<'_, PyAny>>,
        asset_id: Option<String>,
        prompt_format: Option<&str>,
        raw: bool,
        eagle_config: Option<PathBuf>,
    ) -> PyResult<Self> {
        let model = path_text(path_or_hub_id, "path_or_hub_id")?;
        let tokenizer = tokenizer.map(|t| path_text(t, "tokenizer")).transpose()?;
        let precision: Precision = parse("precision", precision)?;
        let strategy: Strategy = parse("strategy", strategy)?;
        let prompt_format: PromptFormat = match prompt_format {
            Some(text) => parse("prompt_format", text)?,
            None => PromptFormat::default(),
        };
        let loaded = py.allow_threads(move || -> anyhow::Result<(Engine, f64)> {
            let dir = vla_hub::resolve(&model)?;
            let started = Instant::now();
            let engine = if raw {
                Engine::Network(Model::load(
                    &dir,
                    eagle_config.as_deref(),
                    precision,
                    &Device::Cpu,
                )?)
            } else {
                let options =
                    vla_hub::load_options(&dir, tokenizer.as_deref(), asset_id, prompt_format)?;
                Engine::Robot(Box::new(RobotPolicy::load_with(
                    &dir,
                    &options,
                    precision,
                    &Device::Cpu,
                )?))
            };
            Ok((engine, ms(started)))
        });
        let (engine, load_ms) = loaded.map_err(vla_error)?;
        let spec = match &engine {
            Engine::Robot(policy) => {
                let s = policy.spec();
                Spec {
                    family: s.family.to_string(),
                    cameras: s.camera_names(),
                    state_dim: s.required_state_dim,
                    max_state_dim: s.max_state_dim,
                    action_dim: s.action_dim,
                    action_width: s.action_width,
                    chunk_size: s.chunk_size,
                    image_size: s.image_size,
                    every_camera_required: s.every_camera_required,
                    raw: false,
                }
            }
            Engine::Network(model) => Spec {
                family: model.family().to_string(),
                cameras: Vec::new(),
                state_dim: None,
                max_state_dim: None,
                action_dim: model.action_width(),
                action_width: model.action_width(),
                chunk_size: model.chunk_size(),
                image_size: model.image_size(),
                every_camera_required: false,
                raw: true,
            },
        };
        Ok(Self {
            inner: Mutex::new(Inner { engine, strategy }),
            spec,
            load_ms,
        })
    }

    /// What the policy takes and gives: family, cameras, state and action sizes, chunk.
    #[getter]
    fn spec(&self) -> Spec {
        self.spec.clone()
    }

    /// The horizon strategy, as `vla infer --strategy` spells it.
    #[getter]
    fn strategy(&self, py: Python<'_>) -> String {
        py.allow_threads(|| {
            let inner = self
                .inner
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            inner.strategy.to_string()
        })
    }

    /// One chunk from camera frames, the instruction and the raw state — `vla infer --image
    /// … --prompt … --state …` (equal to it bit for bit on the same inputs and seed).
    ///
    /// images: {camera: frame}, the checkpoint's camera names with or without
    /// `observation.images.`; a frame is uint8 (H, W, 3) as cameras give it or float
    /// (3, H, W) in [0, 1] as lerobot batches hold it. state: the robot's raw state.
    /// seed: the noise seed of this chunk (later chunks without a seed take the next seeds);
    /// noise: (chunk, action_width) or (K, chunk, action_width) instead of seeded noise.
    /// rtc: dict(prefix=<the previous chunk's unexecuted actions, rows × action_dim, robot
    /// units>, delay=<steps that run before this chunk arrives>[, horizon=, schedule=,
    /// max_guidance= as --rtc-horizon, --rtc-schedule, --rtc-max-guidance]). capture: None/False (no
    /// attention returned), True (the strategy's step, else step 2), "all", "0,2,9" or a
    /// list of steps; the attention comes back in Chunk.attention.
    #[pyo3(signature = (images, prompt, state=None, seed=None, rtc=None, capture=None, noise=None))]
    #[allow(clippy::too_many_arguments)] // Python's keyword arguments
    fn infer(
        &self,
        py: Python<'_>,
        images: &Bound<'_, PyDict>,
        prompt: &str,
        state: Option<&Bound<'_, PyAny>>,
        seed: Option<&Bound<'_, PyAny>>,
        rtc: Option<&Bound<'_, PyDict>>,
        capture: Option<&Bound<'_, PyAny>>,
        noise: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Chunk> {
        if prompt.trim().is_empty() {
            return Err(input_error(
                "prompt is empty; give the instruction, e.g. \"pick up the red block\"",
            ));
        }
        let no = pyo3::types::PyBool::new(py, false).to_owned().into_any();
        let (call, return_attention) =
            self.call(py, seed_arg(seed)?, noise, rtc, capture.unwrap_or(&no))?;
        let observation = Observation {
            images: arrays::frames(images)?,
            prompt: prompt.to_string(),
            state: state.map(arrays::state).transpose()?,
        };
        self.run(
            py,
            move |inner| inner.observe(observation, call),
            return_attention,
        )
    }

    /// One chunk from the model's raw inputs — `vla infer --inputs FILE`: a dict of arrays
    /// named as that file's tensors (π0.5 / π0: image0…, image_mask0…, tokens, token_mask
    /// [, noise]; GR00T: input_ids, pixel_values, state, embodiment_id [, noise]; bool masks
    /// are taken as uint8), or the path of such a safetensors file. Actions come back in the
    /// model's space, as there. seed (default 0) fills the noise the inputs do not fix.
    #[pyo3(signature = (inputs, seed=None, rtc=None, capture=None, noise=None))]
    fn infer_raw(
        &self,
        py: Python<'_>,
        inputs: &Bound<'_, PyAny>,
        seed: Option<&Bound<'_, PyAny>>,
        rtc: Option<&Bound<'_, PyDict>>,
        capture: Option<&Bound<'_, PyAny>>,
        noise: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Chunk> {
        let no = pyo3::types::PyBool::new(py, false).to_owned().into_any();
        let (call, return_attention) =
            self.call(py, seed_arg(seed)?, noise, rtc, capture.unwrap_or(&no))?;
        if let Ok(dict) = inputs.downcast::<PyDict>() {
            let file = arrays::raw_inputs_file(dict)?;
            let shown = file.path().display().to_string();
            let path = file.path().to_path_buf();
            // The reader names the file it read; here that is the caller's dict.
            return self
                .run(py, move |inner| inner.raw(&path, call), return_attention)
                .map_err(|e| {
                    let message = e.value(py).to_string().replace(&shown, "inputs");
                    crate::error::VlaError::new_err(message)
                });
        }
        let path = PathBuf::from(path_text(inputs, "inputs")?);
        self.run(py, move |inner| inner.raw(&path, call), return_attention)
    }

    fn __repr__(&self) -> String {
        format!("Policy({})", self.spec.__repr__())
    }
}

/// `seed=`: a whole number the noise generator takes (0 ≤ seed < 2**64), refused as a
/// `VlaError` like every other argument rather than as pyo3's OverflowError.
fn seed_arg(seed: Option<&Bound<'_, PyAny>>) -> PyResult<Option<u64>> {
    seed.map(|value| {
        value
            .extract::<u64>()
            .map_err(|_| input_error(format!("seed {value}: a whole number from 0 to 2**64 - 1")))
    })
    .transpose()
}

/// A str or os.PathLike argument as text.
fn path_text(value: &Bound<'_, PyAny>, what: &str) -> PyResult<String> {
    if let Ok(text) = value.extract::<String>() {
        return Ok(text);
    }
    value
        .extract::<PathBuf>()
        .map(|p| p.to_string_lossy().into_owned())
        .map_err(|_| {
            input_error(format!(
                "{what}: give a str or os.PathLike (a directory, a file or a hub id)"
            ))
        })
}
