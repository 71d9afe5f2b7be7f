//! `vla serve`: the policy behind openpi's websocket protocol (crates/server), so existing
//! openpi clients (`openpi_client.websocket_client_policy.WebsocketClientPolicy`) drive it
//! unchanged.
//!
//! * Observation keys: the checkpoint's input feature names (`observation.images.X`,
//!   `observation.state`), the same with `/` for `.`, nested maps, and `prompt`.
//!   Images: uint8 (kept byte for byte) or float in [0, 1], H×W×3 or 3×H×W (a leading batch
//!   dimension of 1 is accepted), any size (resized like `vla infer`). A camera that is not
//!   sent is masked off (as lerobot does); a top-level `observation.images.*` key that is not
//!   one of the checkpoint's cameras is refused (a typo would otherwise silently mask it).
//!   `prompt` is required; `observation.state` is required when the checkpoint has a state
//!   and must have exactly its length and be finite.
//! * Reply: `actions` (chunk × action_dim, float32, in the robot's units), `execution_horizon`
//!   (from `--strategy`), `policy_timing` `{infer_ms, horizon_ms}`, `noise_seed` (the seed this
//!   chunk's noise was drawn with) and vla-server's `server_timing`. Errors: one text frame with a one-line reason, then close (1007 for an
//!   observation that does not fit, 1011 for a model failure); other clients are unaffected.
//! * Seeds: the noise seed is set once (`--seed S`) and advances by one per predicted chunk,
//!   in the order the (serialised) requests are served. So the first reply of a server started
//!   with `--seed S` equals `vla infer --seed S` on the same observation, the second equals
//!   `vla infer --seed S+1`, and so on; each reply carries its `noise_seed`, so any reply is
//!   reproduced by `vla infer --seed <noise_seed>`. A refused or failed request uses no seed.
//! * Default host 127.0.0.1: the server executes no code for clients, but it drives a robot;
//!   pass `--host 0.0.0.0` deliberately to expose it on the network.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use autohorizon::runner::ChunkPolicy;
use autohorizon::strategy::{ChunkRequest, HorizonStrategy, Strategy};
use candle_core::Device;
use vla_policy::{Precision, RobotPolicy};
use vla_preprocess::RgbImage;
use vla_server::codec::DKind;
use vla_server::{
    ImageLayout, InputFeature, Metadata, Observation, PolicyError, PolicyReply, ServeConfig,
    ServedPolicy, Server, ShutdownHandle, Value, DEFAULT_MAX_MESSAGE_BYTES,
};

use crate::model_source;

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Checkpoint directory (config.json + model.safetensors).
    #[arg(long)]
    model: String,
    /// Interface to bind. 127.0.0.1 keeps the robot policy off the network; use 0.0.0.0 (openpi's
    /// default) deliberately.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port; 0 picks a free one (printed in the `listening on` line).
    #[arg(long, default_value_t = vla_server::DEFAULT_PORT)]
    port: u16,
    /// autohorizon | static:E | random[:SEED] | action-trigger:T | uncertainty:T[:K]
    #[arg(long, default_value = "autohorizon")]
    strategy: Strategy,
    /// tokenizer.json to use instead of the checkpoint's.
    #[arg(long)]
    tokenizer: Option<PathBuf>,
    /// f32 (parity with the reference) or bf16.
    #[arg(long, default_value = "f32")]
    precision: Precision,
    /// Seed of the first chunk's noise; each served chunk uses the next one.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Larger requests are refused (close 1009).
    #[arg(long, default_value_t = DEFAULT_MAX_MESSAGE_BYTES)]
    max_message_bytes: usize,
}

pub fn run(args: ServeArgs) -> Result<()> {
    let dir = model_source::resolve(&args.model)?;
    let started = Instant::now();
    let mut policy = RobotPolicy::load(
        &dir,
        args.tokenizer.as_deref(),
        args.precision,
        &Device::Cpu,
    )
    .with_context(|| format!("{}: cannot load the policy", dir.display()))?;
    for warning in policy.load_warnings() {
        eprintln!("warning: {warning}");
    }
    policy.set_seed(args.seed);
    let model_name = model_name(&dir);
    let engine = Engine::new(
        policy,
        args.strategy.clone(),
        model_name,
        dir.display().to_string(),
        args.seed,
    );
    let load_ms = started.elapsed().as_secs_f64() * 1e3;

    let config = ServeConfig {
        max_message_bytes: args.max_message_bytes,
        ..ServeConfig::new(args.host.clone(), args.port)
    };
    let server = Server::bind(config)?;
    let shutdown = ShutdownHandle::new();
    shutdown.install_signal_handler()?;
    eprintln!(
        "vla serve: {} ({} camera(s), chunk {}×{}, strategy {}, seed {}) loaded in {load_ms:.0} ms",
        engine.model_dir,
        engine.cameras.len(),
        engine.chunk_size,
        engine.action_dim,
        engine.strategy,
        args.seed
    );
    eprintln!("listening on ws://{}", server.local_addr());
    let stats = server.run(engine, &shutdown)?;
    let count = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
    eprintln!(
        "vla serve: stopped after {} connection(s), {} replies, {} refused",
        count(&stats.connections),
        count(&stats.replies),
        count(&stats.rejected)
    );
    Ok(())
}

/// The checkpoint directory's name, skipping lerobot's generic ones
/// (`…/tiny_f32_1cam/checkpoint`, `…/checkpoints/last/pretrained_model`).
fn model_name(dir: &std::path::Path) -> String {
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    dir.ancestors()
        .filter_map(|d| d.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .find(|n| {
            !matches!(
                n.as_str(),
                "checkpoint" | "checkpoints" | "pretrained_model" | "last"
            )
        })
        .unwrap_or_else(|| "pi05".into())
}

const STATE_KEY: &str = "observation.state";
const PROMPT_KEY: &str = "prompt";

/// RobotPolicy + horizon strategy, as vla-server drives it (on its single worker thread).
struct Engine {
    policy: RobotPolicy,
    strategy: Strategy,
    request: ChunkRequest,
    model_name: String,
    model_dir: String,
    seed: u64,
    /// Seed of the next served chunk's noise; advanced only by chunks actually predicted.
    next_seed: u64,
    cameras: Vec<String>,
    image_size: usize,
    state_dim: Option<usize>,
    chunk_size: usize,
    action_dim: usize,
}

impl Engine {
    fn new(
        policy: RobotPolicy,
        strategy: Strategy,
        model_name: String,
        model_dir: String,
        seed: u64,
    ) -> Self {
        let cfg = policy.model().config();
        let (image_size, state_dim, chunk_size) =
            (cfg.vision.image_size, cfg.state_dim, cfg.chunk_size);
        let action_dim = policy.action_dim();
        let cameras = policy.camera_names();
        let request = strategy.request();
        Engine {
            policy,
            strategy,
            request,
            model_name,
            model_dir,
            seed,
            next_seed: seed,
            cameras,
            image_size,
            state_dim,
            chunk_size,
            action_dim,
        }
    }

    fn observation(&self, obs: &Observation) -> Result<vla_policy::Observation, PolicyError> {
        let prompt = obs.string(PROMPT_KEY)?;
        for key in obs.keys() {
            let name = key.replace('/', ".");
            if name.starts_with("observation.images.") && !self.cameras.contains(&name) {
                return Err(PolicyError::BadObservation(format!(
                    "'{key}': not a camera of this checkpoint (cameras: {}; a camera not sent is masked)",
                    self.cameras.join(", ")
                )));
            }
        }
        let mut images = Vec::with_capacity(self.cameras.len());
        for camera in &self.cameras {
            if obs.contains(camera) {
                images.push((camera.clone(), camera_image(obs, camera)?));
            }
        }
        let state = match self.state_dim {
            Some(n) => Some(obs.f32_vector_len(STATE_KEY, n)?),
            None if obs.contains(STATE_KEY) => Some(obs.f32_vector(STATE_KEY)?),
            None => None,
        };
        Ok(vla_policy::Observation {
            images,
            prompt,
            state,
        })
    }
}

/// The camera frame as RGB bytes: a uint8 array's own bytes (lossless), a float image
/// (validated in [0, 1] by vla-server) as round(x·255).
fn camera_image(obs: &Observation, name: &str) -> Result<RgbImage, PolicyError> {
    let image = obs.image(name)?; // shape, dtype and range checks with one-line reasons
    let (w, h) = (image.width, image.height);
    let rgb = match obs.get(name) {
        Some(Value::NdArray(a)) if a.dtype.kind == DKind::UInt && a.dtype.size == 1 => {
            match image.source_layout {
                ImageLayout::Hwc => RgbImage::from_hwc(w, h, a.data.clone()),
                ImageLayout::Chw => RgbImage::from_chw(w, h, &a.data),
            }
        }
        _ => RgbImage::from_hwc(
            w,
            h,
            image
                .data
                .iter()
                .map(|x| (x * 255.0).round() as u8)
                .collect(),
        ),
    };
    rgb.map_err(|e| PolicyError::BadObservation(format!("'{name}': {e}")))
}

fn seed_value(seed: u64) -> Value {
    i64::try_from(seed)
        .map(Value::Int)
        .unwrap_or(Value::UInt(seed))
}

fn policy_error(e: vla_policy::PolicyError) -> PolicyError {
    match e {
        vla_policy::PolicyError::Input(reason) => PolicyError::BadObservation(reason),
        other => PolicyError::Internal(other.to_string()),
    }
}

impl ServedPolicy for Engine {
    fn metadata(&self) -> Metadata {
        let s = self.image_size;
        let mut input_features: Vec<InputFeature> = self
            .cameras
            .iter()
            .map(|c| InputFeature::new(c.clone(), "uint8", vec![s, s, 3]))
            .collect();
        if let Some(n) = self.state_dim {
            input_features.push(InputFeature::new(STATE_KEY, "float32", vec![n]));
        }
        input_features.push(InputFeature::new(PROMPT_KEY, "str", vec![]));
        // Per-reply horizons vary except for static:E; advertise E there, the whole chunk otherwise.
        let execution_horizon = match &self.strategy {
            Strategy::Static(st) => st.horizon().clamp(1, self.chunk_size),
            _ => self.chunk_size,
        };
        let strs = |v: &[String]| Value::Array(v.iter().map(|c| Value::from(c.as_str())).collect());
        Metadata {
            model_name: self.model_name.clone(),
            chunk_size: self.chunk_size,
            action_dim: self.action_dim,
            execution_horizon,
            input_features,
            extra: vec![
                ("model_dir".into(), Value::from(self.model_dir.as_str())),
                ("camera_features".into(), strs(&self.cameras)),
                (
                    "image_resolution".into(),
                    Value::Array(vec![Value::from(s), Value::from(s)]),
                ),
                (
                    "strategy".into(),
                    Value::from(self.strategy.to_string().as_str()),
                ),
                ("execution_horizon_per_reply".into(), Value::Bool(true)),
                ("seed".into(), seed_value(self.seed)),
            ],
        }
    }

    fn infer(&mut self, obs: &Observation) -> Result<PolicyReply, PolicyError> {
        let observation = self.observation(obs)?;
        let seed = self.next_seed;
        self.policy.set_seed(seed);
        let started = Instant::now();
        // RobotPolicy's ChunkPolicy impl attaches what the strategy asked for (attention, samples).
        let chunk = ChunkPolicy::predict(&mut self.policy, &observation, &self.request)
            .map_err(policy_error)?;
        self.next_seed = seed.wrapping_add(1);
        let infer_ms = started.elapsed().as_secs_f64() * 1e3;
        let started = Instant::now();
        let decision = self
            .strategy
            .decide(&chunk)
            .map_err(|e| PolicyError::Internal(format!("horizon strategy: {e}")))?;
        let horizon_ms = started.elapsed().as_secs_f64() * 1e3;
        let mut reply = PolicyReply::new(chunk.actions, chunk.prediction_horizon, chunk.action_dim)
            .with_execution_horizon(decision.horizon);
        reply.policy_timing = vec![
            ("infer_ms".into(), infer_ms),
            ("horizon_ms".into(), horizon_ms),
        ];
        reply.extra = vec![("noise_seed".into(), seed_value(seed))];
        Ok(reply)
    }
}
