//! The [`RobotPolicy`] behind openpi's websocket protocol (`vla-server`), so existing openpi
//! clients (`openpi_client.websocket_client_policy.WebsocketClientPolicy`) drive it unchanged.
//!
//! * Observation keys: the checkpoint's input feature names (`observation.images.X`,
//!   `observation.state`), the same with `/` for `.`, nested maps, and `prompt`.
//!   Images: uint8 (kept byte for byte) or float in [0, 1], H×W×3 or 3×H×W (a leading batch
//!   dimension of 1 is accepted), any size (resized like `vla infer`). A camera that is not
//!   sent is masked off (as lerobot does); a top-level `observation.images.*` key that is not
//!   one of the checkpoint's cameras, or any other image-shaped array that feeds no camera, is
//!   refused (a typo would otherwise silently mask it). A client's own keys (openpi's LIBERO
//!   `observation/image`) feed cameras through a [`CameraMap`] (`vla serve --camera-map`).
//!   `prompt` is required; `observation.state` is required when the checkpoint has a state
//!   and must have exactly its length and be finite.
//! * Reply: `actions` (chunk × action_dim, float32, in the robot's units), `execution_horizon`
//!   (from the strategy), `policy_timing` `{infer_ms, horizon_ms}`, `noise_seed` (the seed this
//!   chunk's noise was drawn with) and vla-server's `server_timing`. Errors: one text frame
//!   with a one-line reason, then close (1007 for an observation that does not fit, 1011 for a
//!   model failure); other clients are unaffected.
//! * Seeds: the noise seed is set once and advances by one per predicted chunk, in the order
//!   the (serialised) requests are served. So the first reply of a server started with seed S
//!   equals `vla infer --seed S` on the same observation, the second `vla infer --seed S+1`,
//!   and so on; each reply carries its `noise_seed`. A refused or failed request uses no seed.

use std::time::Instant;

use autohorizon::strategy::{ChunkRequest, HorizonStrategy, Strategy};
use autohorizon::{RealtimePolicy, Remainder};
use vla_core::PolicyError;
use vla_preprocess::RgbImage;
use vla_server::codec::DKind;
use vla_server::{
    ImageLayout, InputFeature, Metadata, PolicyReply, RequestError, ServedPolicy, Value,
    WireObservation,
};

use crate::camera_map::CameraMap;
use crate::policy::RobotPolicy;
use vla_core::family::Observation;

/// The checkpoint directory's name, skipping lerobot's generic ones
/// (`…/tiny_f32_1cam/checkpoint`, `…/checkpoints/last/pretrained_model`).
pub fn model_name(dir: &std::path::Path) -> String {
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
/// Real-time chunking, per observation: the previous chunk's unexecuted actions (rows ×
/// action_dim, the robot's units, as replies give them) and how many of them will have run
/// when this reply arrives. Without them a reply is unguided.
const RTC_PREFIX_KEY: &str = "rtc_prefix";
const RTC_DELAY_KEY: &str = "rtc_delay";

/// [`RobotPolicy`] + a horizon strategy, as vla-server drives it (on its single worker
/// thread): openpi observations in, openpi replies with the chosen `execution_horizon` out.
pub struct OpenpiPolicy {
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
    /// The state length the stats fix, checked when the request is decoded.
    state_dim: Option<usize>,
    /// The length config.json declares (an upper bound without stats).
    declared_state_dim: Option<usize>,
    chunk_size: usize,
    action_dim: usize,
    camera_map: CameraMap,
}

impl OpenpiPolicy {
    pub fn new(
        policy: RobotPolicy,
        strategy: Strategy,
        model_name: String,
        model_dir: String,
        seed: u64,
    ) -> Self {
        let spec = policy.spec();
        let (image_size, declared_state_dim, chunk_size) =
            (spec.image_size, spec.max_state_dim, spec.chunk_size);
        let state_dim = spec.required_state_dim;
        let action_dim = spec.action_dim;
        let cameras = spec.camera_names();
        let request = strategy.request();
        OpenpiPolicy {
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
            declared_state_dim,
            chunk_size,
            action_dim,
            camera_map: CameraMap::default(),
        }
    }

    /// Feed cameras from a client's own keys (`KEY=CAMERA`, `KEY=` ignores it): see
    /// [`CameraMap`]; e.g. [`OPENPI_LIBERO`](crate::camera_map::OPENPI_LIBERO).
    pub fn with_camera_map<S: AsRef<str>>(mut self, items: &[S]) -> Result<Self, String> {
        self.camera_map = CameraMap::parse(items, &self.cameras)?;
        Ok(self)
    }

    /// One line for a log: the checkpoint, its cameras, the chunk, the strategy and the seed.
    pub fn summary(&self) -> String {
        format!(
            "{} ({} camera(s), chunk {}×{}, strategy {}, seed {})",
            self.model_dir,
            self.cameras.len(),
            self.chunk_size,
            self.action_dim,
            self.strategy,
            self.seed
        )
    }

    fn observation(&self, obs: &WireObservation) -> Result<Observation, RequestError> {
        let prompt = obs.string(PROMPT_KEY)?;
        if let Some(reason) = self.camera_map.unused_image(obs, &self.cameras) {
            return Err(RequestError::BadObservation(reason));
        }
        let mut images = Vec::with_capacity(self.cameras.len());
        for camera in &self.cameras {
            if let Some(key) = self.camera_map.source(obs, camera) {
                images.push((camera.clone(), camera_image(obs, key)?));
            }
        }
        let state = match self.state_dim {
            Some(n) => Some(obs.f32_vector_len(STATE_KEY, n)?),
            // The policy checks that it is no longer than the config declares.
            None if obs.contains(STATE_KEY) || self.declared_state_dim.is_some() => {
                Some(obs.f32_vector(STATE_KEY)?)
            }
            None => None,
        };
        Ok(Observation {
            images,
            prompt,
            state,
        })
    }

    /// The observation's RTC remainder and delay, if it carries them.
    fn remainder(&self, obs: &WireObservation) -> Result<Option<Remainder>, RequestError> {
        let delay = match obs.get(RTC_DELAY_KEY) {
            None => None,
            Some(Value::Int(d)) if *d >= 0 => Some(*d as usize),
            Some(Value::UInt(d)) => Some(usize::try_from(*d).unwrap_or(usize::MAX)),
            Some(other) => {
                return Err(RequestError::BadObservation(format!(
                    "'{RTC_DELAY_KEY}': expected a non-negative integer, got {}",
                    other.describe()
                )))
            }
        };
        let bad = |reason: String| Err(RequestError::BadObservation(reason));
        match (obs.contains(RTC_PREFIX_KEY), delay) {
            (false, None) => Ok(None),
            (false, Some(_)) => bad(format!(
                "'{RTC_DELAY_KEY}' without '{RTC_PREFIX_KEY}': send the remainder beside it"
            )),
            (true, None) => bad(format!(
                "'{RTC_PREFIX_KEY}' without '{RTC_DELAY_KEY}': send the inference delay in actions"
            )),
            (true, Some(delay)) => {
                let (actions, shape) = obs.f32_array(RTC_PREFIX_KEY)?;
                match shape.as_slice() {
                    [rows, dim] if *rows >= 1 && *rows <= self.chunk_size && *dim == self.action_dim => {
                        Ok(Some(Remainder {
                            actions,
                            rows: *rows,
                            action_dim: *dim,
                            delay,
                        }))
                    }
                    shape => bad(format!(
                        "'{RTC_PREFIX_KEY}': shape {shape:?}, expected (rows, {}) with 1 to {} rows, in the robot's units",
                        self.action_dim, self.chunk_size
                    )),
                }
            }
        }
    }
}

/// The camera frame as RGB bytes: a uint8 array's own bytes (lossless), a float image
/// (validated in [0, 1] by vla-server) as round(x·255).
fn camera_image(obs: &WireObservation, name: &str) -> Result<RgbImage, RequestError> {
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
    rgb.map_err(|e| RequestError::BadObservation(format!("'{name}': {e}")))
}

fn seed_value(seed: u64) -> Value {
    i64::try_from(seed)
        .map(Value::Int)
        .unwrap_or(Value::UInt(seed))
}

fn request_error(e: PolicyError) -> RequestError {
    match e {
        PolicyError::Input(reason) => RequestError::BadObservation(reason),
        PolicyError::Preprocess(e) => RequestError::BadObservation(e.to_string()),
        other => RequestError::Internal(other.to_string()),
    }
}

impl ServedPolicy for OpenpiPolicy {
    fn metadata(&self) -> Metadata {
        let s = self.image_size;
        let mut input_features: Vec<InputFeature> = self
            .cameras
            .iter()
            .map(|c| InputFeature::new(c.clone(), "uint8", vec![s, s, 3]))
            .collect();
        if let Some(n) = self.state_dim.or(self.declared_state_dim) {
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

    fn infer(&mut self, obs: &WireObservation) -> Result<PolicyReply, RequestError> {
        let observation = self.observation(obs)?;
        let remainder = self.remainder(obs)?;
        let seed = self.next_seed;
        self.policy.set_seed(seed);
        let started = Instant::now();
        // RobotPolicy's predict attaches what the strategy asked for (attention, samples), guided
        // by the remainder when the observation carries one.
        let chunk = RealtimePolicy::predict(
            &mut self.policy,
            &observation,
            &self.request,
            remainder.as_ref(),
        )
        .map_err(request_error)?;
        self.next_seed = seed.wrapping_add(1);
        let infer_ms = started.elapsed().as_secs_f64() * 1e3;
        let started = Instant::now();
        let decision = self
            .strategy
            .decide(&chunk)
            .map_err(|e| RequestError::Internal(format!("horizon strategy: {e}")))?;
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
