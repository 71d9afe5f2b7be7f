//! `vla infer`: one chunk from raw model inputs (`--inputs`) or from camera images, a prompt
//! and a state (`--image`, `--prompt`, `--state`), with its execution horizon.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use autohorizon::alg::AutoHorizonConfig;
use autohorizon::strategy::{ChunkRequest, HorizonStrategy, PredictedChunk, Strategy};
use candle_core::{Device, Tensor};
use vla_core::{AttentionCapture, RtcGuide, SampleOptions};
use vla_robot::{
    sample_chunks, strategy_chunk, Intervention, Model, Observation, Precision, RobotPolicy,
    StepSelection,
};

use crate::checkpoint_args::CheckpointArgs;
use crate::output::{chunk_table, json_rows, write_safetensors, CAPTURED_STEPS_KEY, DUMP_TENSOR};
use crate::rtc_args::{RemainderArgs, RtcArgs};
use crate::{model_source, npy, picture};

#[derive(clap::Args)]
pub struct InferArgs {
    /// Checkpoint directory (config.json + weights), π0.5 or GR00T N1.5 (its config says which).
    #[arg(long)]
    model: String,
    /// Raw model inputs as safetensors: π0.5's image0…, image_mask0…, tokens, token_mask
    /// [, noise]; GR00T's input_ids, pixel_values, state, embodiment_id [, noise].
    #[arg(long, conflicts_with_all = ["images", "prompt", "state"])]
    inputs: Option<PathBuf>,
    /// GR00T with --inputs: Eagle 2.5's config.json (default: GR00T N1.5's; with images, the
    /// Eagle processor directory's, see --tokenizer).
    #[arg(long, value_name = "CONFIG.json", requires = "inputs")]
    eagle_config: Option<PathBuf>,
    /// A camera image, `PATH` or `CAMERA=PATH`; repeat for several cameras (slot order).
    #[arg(long = "image", value_name = "[CAMERA=]PATH")]
    images: Vec<String>,
    /// The instruction.
    #[arg(long)]
    prompt: Option<String>,
    /// Robot state, comma-separated, in the robot's units.
    #[arg(long, allow_hyphen_values = true)]
    state: Option<String>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Write the captured attention (steps, layers, heads, chunk, keys) to this safetensors file.
    #[arg(long, value_name = "OUT.safetensors")]
    dump_attention: Option<PathBuf>,
    /// Draw the capture step's attention (the strategy's, else step 2) as a PNG: the action
    /// queries' attention over vision | language | action keys, and the action
    /// self-attention with the execution horizon marked.
    #[arg(long, value_name = "OUT.png")]
    attention_png: Option<PathBuf>,
    /// Denoising steps whose attention to capture: all, none, or e.g. 0,2,9.
    #[arg(long, default_value = "none")]
    capture_steps: StepSelection,
    /// autohorizon[:Q:TAU[:STEP]] | static:E | random[:SEED] | action-trigger:T | uncertainty:T[:K]
    #[arg(long, default_value = "autohorizon")]
    strategy: Strategy,
    /// Seed of the flow-matching noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Noise as .npy, (chunk, action width) or (samples, chunk, action width); the width is
    /// π0.5's max_action_dim, GR00T's action_dim.
    #[arg(long, value_name = "FILE.npy")]
    noise: Option<PathBuf>,
    #[command(flatten)]
    checkpoint: CheckpointArgs,
    /// f32 (parity with the reference), bf16, or auto (bf16 where this CPU's bf16 kernels are
    /// at least as fast as f32's, else f32).
    #[arg(long, default_value = "f32")]
    pub(crate) precision: Precision,
    /// Attention intervention at every expert layer and step (π0.5): mask-lang | var-l:ALPHA.
    #[arg(long)]
    intervention: Option<Intervention>,
    #[command(flatten)]
    remainder: RemainderArgs,
    #[command(flatten)]
    rtc: RtcArgs,
}

/// What one inference produced, whichever way its inputs came.
struct Outcome {
    chunk: PredictedChunk,
    capture: Option<AttentionCapture>,
    /// Further captured attention for the dump (GR00T's cross-attention).
    extra_attention: Vec<(String, Vec<usize>, Vec<f32>)>,
    warnings: Vec<String>,
    timings_ms: Vec<(&'static str, f64)>,
    /// The picture's names of the key blocks before the token slots, and their title.
    cameras: Vec<String>,
    context: &'static str,
}

pub fn run(args: InferArgs) -> Result<()> {
    let dir = model_source::resolve(&args.model)?;
    let mut strategy = args.strategy.clone();
    let request = strategy.request();
    let mut capture = match request.capture_step {
        Some(step) => args.capture_steps.clone().with(step),
        None => args.capture_steps.clone(),
    };
    // The step the picture shows: the strategy's capture step, else AutoHorizon's default.
    let picture_step = request
        .capture_step
        .unwrap_or(AutoHorizonConfig::DEFAULT_CAPTURE_STEP);
    if args.attention_png.is_some() {
        capture = capture.with(picture_step);
    }
    model_source::preload_with_progress(&dir);
    let outcome = match &args.inputs {
        Some(inputs) => infer_raw(&args, &dir, inputs, &request, capture)?,
        None => infer_observation(&args, &dir, &request, capture)?,
    };
    let started = Instant::now();
    let decision = strategy
        .decide(&outcome.chunk)
        .context("horizon strategy")?;
    let decision_ms = started.elapsed().as_secs_f64() * 1e3;

    if let (Some(path), Some(capture)) = (&args.dump_attention, &outcome.capture) {
        let steps = serde_json::to_string(&capture.steps)?;
        let mut tensors = vec![(DUMP_TENSOR, capture.shape().to_vec(), &capture.weights[..])];
        for (name, shape, values) in &outcome.extra_attention {
            tensors.push((name.as_str(), shape.clone(), &values[..]));
        }
        write_safetensors(
            path,
            &tensors,
            Some([(CAPTURED_STEPS_KEY.to_string(), steps)].into()),
        )?;
    } else if let Some(path) = &args.dump_attention {
        bail!(
            "{}: nothing was captured (pass --capture-steps)",
            path.display()
        );
    }

    if let Some(path) = &args.attention_png {
        let capture = outcome
            .capture
            .as_ref()
            .context("no attention was captured for the picture")?;
        let cameras = outcome.cameras.clone();
        let notes = picture::Annotations {
            step: picture_step,
            horizon: decision.horizon,
            forward_backward: decision.estimate.as_ref().map(|e| (e.forward, e.backward)),
            strategy: &strategy.to_string(),
            cameras,
            context: outcome.context,
        };
        picture::write(path, capture, &notes)
            .with_context(|| format!("{}: attention picture", path.display()))?;
    }

    let chunk = &outcome.chunk;
    for warning in &outcome.warnings {
        eprintln!("warning: {warning}");
    }
    let mut timings = outcome.timings_ms.clone();
    timings.push(("horizon", decision_ms));
    if args.json {
        let mut json = serde_json::json!({
            "actions": json_rows(&chunk.actions, chunk.action_dim),
            "horizon": decision.horizon,
            "strategy": strategy.to_string(),
            "chunk_size": chunk.prediction_horizon,
            "action_dim": chunk.action_dim,
            "timings_ms": timings.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
        });
        if let Some(estimate) = &decision.estimate {
            json["forward"] = estimate.forward.into();
            json["backward"] = estimate.backward.into();
        }
        if let Some(capture) = &outcome.capture {
            json["captured_steps"] = serde_json::json!(capture.steps);
        }
        println!("{json}");
    } else {
        print!(
            "{}",
            chunk_table(&chunk.actions, chunk.action_dim, decision.horizon)
        );
        println!(
            "chunk {} × {} · strategy {} · execution horizon {}",
            chunk.prediction_horizon, chunk.action_dim, strategy, decision.horizon
        );
        let timing_line: Vec<String> = timings
            .iter()
            .map(|(k, v)| format!("{k} {v:.1} ms"))
            .collect();
        println!("timings: {}", timing_line.join(" · "));
    }
    Ok(())
}

/// Noise for `samples` chunks: from `--noise`, else from the inputs file (first sample),
/// with seeded draws for any sample neither provides.
fn noise_for(
    args: &InferArgs,
    given: Option<Tensor>,
    samples: usize,
    chunk: usize,
    dim: usize,
) -> Result<Tensor> {
    let device = Device::Cpu;
    let given = match &args.noise {
        Some(path) => {
            let array = npy::read(path)?;
            let rows = match array.shape.as_slice() {
                [c, d] if *c == chunk && *d == dim => 1,
                [k, c, d] if *c == chunk && *d == dim => *k,
                shape => bail!("{}: noise has shape {shape:?}, expected ({chunk}, {dim}) or (K, {chunk}, {dim})", path.display()),
            };
            if let Some(i) = array.data.iter().position(|v| !v.is_finite()) {
                bail!(
                    "{}: noise holds a non-finite value at flat index {i}",
                    path.display()
                );
            }
            Some(Tensor::from_vec(array.data, (rows, chunk, dim), &device)?)
        }
        None => given,
    };
    Ok(vla_core::noise::complete(
        given,
        args.seed,
        (samples, chunk, dim),
        &device,
    )?)
}

fn infer_raw(
    args: &InferArgs,
    dir: &Path,
    inputs_path: &Path,
    request: &ChunkRequest,
    capture: StepSelection,
) -> Result<Outcome> {
    let started = Instant::now();
    let model = Model::load(
        dir,
        args.eagle_config.as_deref(),
        args.precision,
        &Device::Cpu,
    )?;
    let load_ms = started.elapsed().as_secs_f64() * 1e3;
    let raw = model.load_inputs(inputs_path)?;
    let samples = request.samples.max(1);
    let (chunk, dim) = (model.chunk_size(), model.action_width());
    if let Some(noise) = &raw.noise {
        if !matches!(noise.dims(), [k, c, d] if *k >= 1 && *c == chunk && *d == dim) {
            bail!(
                "{}: tensor `noise` has shape {:?}, expected [1, {chunk}, {dim}] (chunk, action width)",
                inputs_path.display(),
                noise.dims()
            );
        }
    }
    let noise = noise_for(args, raw.noise.clone(), samples, chunk, dim)?;

    // The remainder is in the model's space here, as --inputs reports actions.
    let rtc = match args.remainder.read(chunk, dim)? {
        Some((file, delay)) => Some(RtcGuide {
            remainder: Tensor::from_vec(file.values, (file.rows, file.width), &Device::Cpu)?,
            delay,
            settings: args.rtc.settings(),
        }),
        None => None,
    };
    let options = SampleOptions {
        num_steps: None,
        capture,
        intervention: args.intervention,
        rtc,
    };
    let sampled = sample_chunks(&*model, &raw.inputs, &noise, &options)?;
    let (prefix_ms, denoise_ms) = (
        sampled.encode_time.as_secs_f64() * 1e3,
        sampled.sample_time.as_secs_f64() * 1e3,
    );
    let (rows, sample) = (sampled.rows, sampled.sample);
    let predicted = strategy_chunk(rows, dim, sample.attention.as_ref(), request)?;
    let (cameras, context) = model.context_keys();
    Ok(Outcome {
        chunk: predicted,
        capture: sample.attention,
        extra_attention: sample.extra_attention,
        warnings: Vec::new(),
        timings_ms: vec![
            ("load", load_ms),
            ("prefix", prefix_ms),
            ("denoise", denoise_ms),
        ],
        cameras,
        context,
    })
}

fn infer_observation(
    args: &InferArgs,
    dir: &Path,
    request: &ChunkRequest,
    capture: StepSelection,
) -> Result<Outcome> {
    let Some(prompt) = &args.prompt else {
        bail!("give --inputs FILE, or --prompt TEXT with --image PATH (see vla infer --help)");
    };
    if prompt.trim().is_empty() {
        bail!("--prompt is empty; give the instruction, e.g. --prompt \"pick up the red block\"");
    }
    // Parse the cheap inputs before the (possibly large) model load.
    let state = args.state.as_deref().map(parse_state).transpose()?;
    let device = Device::Cpu;
    let started = Instant::now();
    let options = args.checkpoint.load_options(dir)?;
    let mut policy = RobotPolicy::load_with(dir, &options, args.precision, &device)?;
    let load_ms = started.elapsed().as_secs_f64() * 1e3;
    policy.intervention = args.intervention;
    policy.extra_capture = capture;
    policy.set_seed(args.seed);
    policy.rtc = args.rtc.settings();

    let cameras = policy.camera_names();
    let mut images = Vec::new();
    for (i, spec) in args.images.iter().enumerate() {
        let (camera, path) = match spec.split_once('=') {
            Some((name, path)) if !name.contains('/') && !name.is_empty() => {
                (name.to_string(), path)
            }
            _ => match cameras.get(i) {
                Some(name) => (name.clone(), spec.as_str()),
                None => bail!(
                    "{spec}: image {} given but the checkpoint has {} cameras",
                    i + 1,
                    cameras.len()
                ),
            },
        };
        let image = vla_preprocess::load_image(path)?;
        images.push((camera, image));
    }
    let observation = Observation {
        images,
        prompt: prompt.clone(),
        state,
    };

    let spec = policy.spec();
    let samples = request.samples.max(1);
    let noise = match &args.noise {
        Some(_) => Some(noise_for(
            args,
            None,
            samples,
            spec.chunk_size,
            spec.action_width,
        )?),
        None => None,
    };
    // The remainder is in the robot's units here, as this path reports actions; the policy
    // maps it back into the model's space with the checkpoint's stats.
    let remainder = match args.remainder.read(spec.chunk_size, spec.action_dim)? {
        Some((file, delay)) => {
            if file.width != spec.action_dim {
                bail!(
                    "{}: the RTC remainder has {} actions per row; this checkpoint's robot has {} (give it in the units vla infer prints)",
                    file.path.display(),
                    file.width,
                    spec.action_dim
                );
            }
            Some((file.values, delay))
        }
        None => None,
    };
    let started = Instant::now();
    let chunk = policy.predict_chunk_guided(
        &observation,
        request,
        noise,
        remainder
            .as_ref()
            .map(|(values, delay)| (&values[..], *delay)),
    )?;
    let infer_ms = started.elapsed().as_secs_f64() * 1e3;
    let predicted = strategy_chunk(
        chunk.samples,
        chunk.action_dim,
        chunk.attention.as_ref(),
        request,
    )?;
    let mut warnings = policy.load_warnings().to_vec();
    warnings.extend(chunk.warnings);
    let (cameras, context) = policy.model().context_keys();
    Ok(Outcome {
        chunk: predicted,
        capture: chunk.attention,
        extra_attention: chunk.extra_attention,
        warnings,
        timings_ms: vec![("load", load_ms), ("infer", infer_ms)],
        cameras,
        context,
    })
}

fn parse_state(text: &str) -> Result<Vec<f32>> {
    text.split(',')
        .enumerate()
        .map(|(i, item)| {
            let value: f32 = item
                .trim()
                .parse()
                .with_context(|| format!("--state value {i} `{}` is not a number", item.trim()))?;
            if !value.is_finite() {
                bail!("--state value {i} is {value}; the state must be finite");
            }
            Ok(value)
        })
        .collect()
}
