//! The engine behind `vla.Policy`, free of Python: what one call takes (`Call`), the chunk it
//! gives (`Outcome`), and the two paths — `vla infer`'s frames path and its `--inputs` path —
//! run with the GIL released.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context};
use autohorizon::strategy::{HorizonStrategy, PredictedChunk, Strategy};
use candle_core::{Device, Tensor};
use vla_core::{AttentionCapture, RtcGuide, RtcSettings, SampleOptions};
use vla_robot::{
    sample_chunks, strategy_chunk, Model, Network, Observation, RobotPolicy, StepSelection,
};

/// The loaded engine: the robot layer (frames, prompt, state), or for `raw=True` the network
/// alone, as `vla infer --inputs` loads it (no tokenizer, no stats needed).
pub enum Engine {
    Robot(Box<RobotPolicy>),
    Network(Model),
}

impl Engine {
    pub fn network(&self) -> &dyn Network {
        match self {
            Engine::Robot(policy) => policy.model(),
            Engine::Network(model) => &**model,
        }
    }
}

/// The engine and its strategy, behind `Policy`'s lock.
pub struct Inner {
    pub engine: Engine,
    pub strategy: Strategy,
}

/// What one chunk call takes, owned, so it can cross into the GIL-free section.
pub struct Call {
    pub seed: Option<u64>,
    pub noise: Option<(Vec<usize>, Vec<f32>)>,
    pub remainder: Option<(Vec<usize>, Vec<f32>, usize)>,
    /// How real-time chunking shapes its guidance (lerobot's `RTCConfig` unless given).
    pub rtc: RtcSettings,
    pub capture: StepSelection,
}

/// A chunk before it becomes Python objects.
pub struct Outcome {
    pub chunk: PredictedChunk,
    pub horizon: usize,
    pub strategy: String,
    pub estimate: Option<(usize, usize)>,
    pub capture: Option<AttentionCapture>,
    pub warnings: Vec<String>,
    pub timings_ms: Vec<(&'static str, f64)>,
}

/// Milliseconds since `started`, as `vla infer --json` reports timings.
pub fn ms(started: Instant) -> f64 {
    started.elapsed().as_secs_f64() * 1e3
}

/// Noise for `samples` chunks: the given rows, seeded draws for any the caller did not give —
/// `vla infer --noise`'s rule.
fn noise_tensor(
    given: Option<Tensor>,
    seed: u64,
    samples: usize,
    chunk: usize,
    width: usize,
) -> anyhow::Result<Tensor> {
    Ok(vla_core::noise::complete(
        given,
        seed,
        (samples, chunk, width),
        &Device::Cpu,
    )?)
}

/// The caller's noise as (K, chunk, width), refused unless finite and of that shape.
fn given_noise(
    noise: Option<(Vec<usize>, Vec<f32>)>,
    chunk: usize,
    width: usize,
) -> anyhow::Result<Option<Tensor>> {
    let Some((shape, values)) = noise else {
        return Ok(None);
    };
    let rows = match shape.as_slice() {
        [c, d] if *c == chunk && *d == width => 1,
        [k, c, d] if *k >= 1 && *c == chunk && *d == width => *k,
        shape => {
            bail!("noise has shape {shape:?}, expected ({chunk}, {width}) or (K, {chunk}, {width})")
        }
    };
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        bail!("noise holds a non-finite value at flat index {i}");
    }
    Ok(Some(Tensor::from_vec(
        values,
        (rows, chunk, width),
        &Device::Cpu,
    )?))
}

/// The RTC remainder (rows × `width`), refused as `vla infer --rtc-prefix` refuses a file.
fn remainder_rows(
    shape: &[usize],
    values: &[f32],
    chunk: usize,
    width: usize,
) -> anyhow::Result<usize> {
    let &[rows, cols] = shape else {
        bail!("rtc prefix has shape {shape:?}, expected (rows, {width}) with at most {chunk} rows");
    };
    if rows == 0 || rows > chunk || cols != width {
        bail!("rtc prefix is {rows} × {cols}: expected 1 to {chunk} rows (the chunk) of {width} actions");
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        bail!(
            "rtc prefix holds a non-finite value at row {}, column {}",
            i / cols,
            i % cols
        );
    }
    Ok(rows)
}

impl Inner {
    /// `vla infer --image … --prompt … --state …`, from the preprocessing to the decision.
    pub fn observe(&mut self, observation: Observation, call: Call) -> anyhow::Result<Outcome> {
        let Engine::Robot(policy) = &mut self.engine else {
            bail!("this policy was loaded with raw=True: only infer_raw runs on it (load it without raw=True for frames, a prompt and a state)");
        };
        let request = self.strategy.request();
        policy.extra_capture = call.capture;
        policy.rtc = call.rtc;
        if let Some(seed) = call.seed {
            policy.set_seed(seed);
        }
        let spec = policy.spec().clone();
        let noise = given_noise(call.noise, spec.chunk_size, spec.action_width)?
            .map(|given| {
                noise_tensor(
                    Some(given),
                    call.seed.unwrap_or(0),
                    request.samples.max(1),
                    spec.chunk_size,
                    spec.action_width,
                )
            })
            .transpose()?;
        // In the robot's units, as this path reports actions; the policy maps it back into
        // the model's space with the checkpoint's stats.
        let remainder = match &call.remainder {
            Some((shape, values, delay)) => {
                remainder_rows(shape, values, spec.chunk_size, spec.action_dim)?;
                Some((&values[..], *delay))
            }
            None => None,
        };
        let started = Instant::now();
        let chunk = policy.predict_chunk_guided(&observation, &request, noise, remainder)?;
        let infer_ms = ms(started);
        let predicted = strategy_chunk(
            chunk.samples,
            chunk.action_dim,
            chunk.attention.as_ref(),
            &request,
        )?;
        let mut warnings = policy.load_warnings().to_vec();
        warnings.extend(chunk.warnings);
        self.decide(
            predicted,
            chunk.attention,
            warnings,
            vec![("infer", infer_ms)],
        )
    }

    /// `vla infer --inputs FILE`: the family's raw-input reader, one encoding, the samples.
    pub fn raw(&mut self, path: &Path, call: Call) -> anyhow::Result<Outcome> {
        let request = self.strategy.request();
        let model = self.engine.network();
        let raw = model.load_inputs(path)?;
        let (chunk, width) = (model.chunk_size(), model.action_width());
        if let Some(noise) = &raw.noise {
            if !matches!(noise.dims(), [k, c, d] if *k >= 1 && *c == chunk && *d == width) {
                bail!(
                    "{}: tensor `noise` has shape {:?}, expected [1, {chunk}, {width}] (chunk, action width)",
                    path.display(),
                    noise.dims()
                );
            }
        }
        let given = match given_noise(call.noise, chunk, width)? {
            Some(given) => Some(given),
            None => raw.noise.clone(),
        };
        let noise = noise_tensor(
            given,
            call.seed.unwrap_or(0),
            request.samples.max(1),
            chunk,
            width,
        )?;
        let mut capture = call.capture;
        if let Some(step) = request.capture_step {
            capture = capture.with(step);
        }
        // In the model's space here, as this path reports actions.
        let rtc = match call.remainder {
            Some((shape, values, delay)) => {
                let rows = remainder_rows(&shape, &values, chunk, width)?;
                Some(RtcGuide {
                    remainder: Tensor::from_vec(values, (rows, width), &Device::Cpu)?,
                    delay,
                    settings: call.rtc,
                })
            }
            None => None,
        };
        let options = SampleOptions {
            num_steps: None,
            capture,
            intervention: None,
            rtc,
        };
        let sampled = sample_chunks(model, &raw.inputs, &noise, &options)?;
        let timings = vec![
            ("prefix", sampled.encode_time.as_secs_f64() * 1e3),
            ("denoise", sampled.sample_time.as_secs_f64() * 1e3),
        ];
        let attention = sampled.sample.attention;
        let predicted = strategy_chunk(sampled.rows, width, attention.as_ref(), &request)?;
        self.decide(predicted, attention, Vec::new(), timings)
    }

    fn decide(
        &mut self,
        chunk: PredictedChunk,
        capture: Option<AttentionCapture>,
        warnings: Vec<String>,
        mut timings_ms: Vec<(&'static str, f64)>,
    ) -> anyhow::Result<Outcome> {
        let started = Instant::now();
        let decision = self.strategy.decide(&chunk).context("horizon strategy")?;
        timings_ms.push(("horizon", ms(started)));
        Ok(Outcome {
            horizon: decision.horizon,
            strategy: self.strategy.to_string(),
            estimate: decision.estimate.map(|e| (e.forward, e.backward)),
            chunk,
            capture,
            warnings,
            timings_ms,
        })
    }
}
