//! GR00T N1.5: loading a checkpoint (Isaac-GR00T or LeRobot layout) and sampling a chunk —
//! the backbone and the VL self-attention once, then Euler steps from t = 0 (noise) to 1 with
//! x ← x + v/steps.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor};
use vla_backbone::AttentionObserver;
use vla_core::rtc::RtcGuide;
use vla_core::weights::{require_dir, NameScheme, Weights};
use vla_core::{
    integrate, CheckpointError, PolicyError, Precision, Result, StepSelection, VelocityField,
};

use crate::action_head::{ActionHead, Embodied};
use crate::capture::{GrootCapture, StepRecorder};
use crate::config::{EagleConfig, GrootConfig};
use crate::eagle::Eagle;

/// GR00T's tensors: Isaac-GR00T names them `backbone.…` / `action_head.…`; lerobot's
/// `GrootPolicy` puts `_groot_model.` in front.
pub const GROOT_NAMES: NameScheme = NameScheme {
    model: "GR00T N1.5",
    root: "action_head.",
    prefixes: &["_groot_model.", ""],
};

/// The family's name, as users see it.
pub const FAMILY_NAME: &str = "GR00T N1.5";

/// One observation as the model takes it (lerobot's processor output, batch 1).
#[derive(Debug, Clone)]
pub struct GrootInputs {
    /// The prompt's token ids, with `tokens_per_image` `<IMG_CONTEXT>` ids per camera.
    pub input_ids: Vec<u32>,
    /// (cameras, 3, S, S) in [-1, 1].
    pub pixel_values: Tensor,
    /// The normalised state, padded to `max_state_dim`.
    pub state: Vec<f32>,
    /// Which embodiment's state encoder, action encoder and decoder to use.
    pub embodiment: usize,
}

/// The vision-language features of one observation: the backbone's output and, after
/// `vlln` and the VL self-attention, what the DiT cross-attends to. Both (1, T, width).
#[derive(Debug, Clone)]
pub struct Encoded {
    pub backbone_features: Tensor,
    pub vl_features: Tensor,
}

#[derive(Debug, Clone)]
pub struct GrootSample {
    /// (1, horizon, action_dim) in the model's normalised action space.
    pub actions: Tensor,
    /// Each step's velocity, (1, horizon, action_dim) each.
    pub velocities: Vec<Tensor>,
    pub attention: Option<GrootCapture>,
    /// Time spent recording attention (zero without capture).
    pub capture_time: Duration,
}

pub struct Groot {
    cfg: GrootConfig,
    eagle_cfg: EagleConfig,
    backbone: Eagle,
    action_head: ActionHead,
    device: Device,
    /// Counts backbone passes, so callers can verify that several noise samples shared one.
    encode_passes: AtomicUsize,
}

/// The GR00T config of a checkpoint directory: Isaac-GR00T's `config.json` itself, or for a
/// LeRobot one (`"type": "groot"`) that of its `base_model_path` (a directory, relative to the
/// checkpoint's own): LeRobot checkpoints store only the policy settings.
fn groot_config(dir: &Path) -> std::result::Result<GrootConfig, CheckpointError> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|source| CheckpointError::Io {
        path: path.clone(),
        source,
    })?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| CheckpointError::BadConfig {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    if json.get("type").and_then(|t| t.as_str()) != Some("groot") {
        return GrootConfig::from_file(&path);
    }
    let base = json
        .get("base_model_path")
        .and_then(|b| b.as_str())
        .ok_or_else(|| CheckpointError::BadConfig {
            path: path.clone(),
            reason: "a LeRobot GR00T config needs `base_model_path`".into(),
        })?;
    let base_dir: PathBuf = dir.join(base);
    let base_config = base_dir.join("config.json");
    if !base_config.is_file() {
        return Err(CheckpointError::BadConfig {
            path,
            reason: format!(
                "base_model_path `{base}` is not a directory with a config.json (looked at {}): \
                 download the base model and point base_model_path at it",
                base_config.display()
            ),
        });
    }
    GrootConfig::from_file(&base_config)
}

impl Groot {
    /// Loads a checkpoint directory. `eagle_config` is Eagle 2.5's `config.json`; `None` takes
    /// the one GR00T N1.5 ships with ([`EagleConfig::n1_5`]).
    pub fn load(
        dir: &Path,
        eagle_config: Option<&Path>,
        precision: Precision,
        device: &Device,
    ) -> Result<Self> {
        require_dir(dir)?;
        let cfg = groot_config(dir)?;
        let eagle_cfg = match eagle_config {
            Some(path) => EagleConfig::from_file(path)?,
            None => EagleConfig::n1_5(),
        };
        let llm = &eagle_cfg.text_config;
        let select = cfg.backbone_cfg.select_layer as usize;
        if select > llm.num_hidden_layers {
            return Err(CheckpointError::BadConfig {
                path: dir.join("config.json"),
                reason: format!(
                    "backbone_cfg.select_layer {select} exceeds the language model's {} layers",
                    llm.num_hidden_layers
                ),
            }
            .into());
        }
        if cfg.action_head_cfg.backbone_embedding_dim != llm.hidden_size {
            return Err(CheckpointError::BadConfig {
                path: dir.join("config.json"),
                reason: format!(
                    "backbone_embedding_dim {} differs from the language model's width {}",
                    cfg.action_head_cfg.backbone_embedding_dim, llm.hidden_size
                ),
            }
            .into());
        }
        let weights = Arc::new(Weights::open(dir, &GROOT_NAMES)?);
        let (vb, errors) = weights.var_builder(precision.weight_dtype(), device);
        let built = Eagle::load(&eagle_cfg, select, vb.pp("backbone").pp("eagle_model")).and_then(
            |backbone| {
                Ok((
                    backbone,
                    ActionHead::load(&cfg.action_head_cfg, vb.pp("action_head"))?,
                ))
            },
        );
        let (backbone, action_head) = built.map_err(|e| match errors.take() {
            Some(checkpoint_error) => PolicyError::Checkpoint(checkpoint_error),
            None => PolicyError::Tensor(e),
        })?;
        Ok(Self {
            cfg,
            eagle_cfg,
            backbone,
            action_head,
            device: device.clone(),
            encode_passes: AtomicUsize::new(0),
        })
    }

    pub fn config(&self) -> &GrootConfig {
        &self.cfg
    }

    pub fn eagle_config(&self) -> &EagleConfig {
        &self.eagle_cfg
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// How many backbone passes this model has run since it was loaded.
    pub fn encode_passes(&self) -> usize {
        self.encode_passes.load(Ordering::Relaxed)
    }

    fn check(&self, inputs: &GrootInputs) -> Result<()> {
        let head = self.action_head.config();
        let bad = |msg: String| Err(PolicyError::Input(msg));
        if inputs.state.len() != head.max_state_dim {
            return bad(format!(
                "state has {} values, the model takes {} (pad with zeros)",
                inputs.state.len(),
                head.max_state_dim
            ));
        }
        if inputs.embodiment >= head.max_num_embodiments {
            return bad(format!(
                "embodiment id {} is out of range: the checkpoint has {} embodiments (0..{})",
                inputs.embodiment,
                head.max_num_embodiments,
                head.max_num_embodiments - 1
            ));
        }
        let vocab = self.eagle_cfg.text_config.vocab_size;
        if let Some(id) = inputs.input_ids.iter().find(|&&id| id as usize >= vocab) {
            return bad(format!(
                "token id {id} is outside the vocabulary of {vocab}"
            ));
        }
        let s = self.eagle_cfg.vision_config.image_size;
        match inputs.pixel_values.dims() {
            [_, 3, h, w] if *h == s && *w == s => {}
            dims => {
                return bad(format!(
                    "pixel_values are {dims:?}, expected (cameras, 3, {s}, {s})"
                ))
            }
        }
        let images = inputs
            .input_ids
            .iter()
            .filter(|&&id| id == self.backbone.image_token())
            .count();
        let cameras = inputs.pixel_values.dims()[0];
        let per = self.backbone.tokens_per_image();
        if images != cameras * per {
            return bad(format!(
                "the prompt has {images} <IMG_CONTEXT> tokens, {cameras} camera(s) need {} ({per} each)",
                cameras * per
            ));
        }
        Ok(())
    }

    /// The cameras through the vision tower and projector alone (what `vla bench` reports as
    /// vision).
    pub fn embed_images(&self, inputs: &GrootInputs) -> Result<Tensor> {
        self.check(inputs)?;
        let pixels = inputs.pixel_values.to_dtype(DType::F32)?;
        Ok(self.backbone.embed_images(&pixels)?)
    }

    /// The backbone and the VL self-attention over one observation: once per chunk.
    pub fn encode(&self, inputs: &GrootInputs) -> Result<Encoded> {
        self.check(inputs)?;
        self.encode_passes.fetch_add(1, Ordering::Relaxed);
        let pixels = inputs.pixel_values.to_dtype(DType::F32)?;
        let backbone_features = self.backbone.forward(&inputs.input_ids, &pixels)?;
        let vl_features = self.action_head.vl_features(&backbone_features)?;
        Ok(Encoded {
            backbone_features,
            vl_features,
        })
    }

    /// A chunk from `noise` (1, horizon, action_dim), recording the DiT's attention at the
    /// `capture` steps.
    pub fn sample(
        &self,
        inputs: &GrootInputs,
        noise: &Tensor,
        capture: &StepSelection,
    ) -> Result<GrootSample> {
        let encoded = self.encode(inputs)?;
        self.sample_encoded(inputs, &encoded, noise, capture)
    }

    /// [`Groot::sample`] on features already computed by [`Groot::encode`]. `noise` is
    /// (B, horizon, action_dim): each row is integrated on its own (B > 1 draws several chunks
    /// from one encoding); attention is recorded for row 0, velocities are row 0's.
    pub fn sample_encoded(
        &self,
        inputs: &GrootInputs,
        encoded: &Encoded,
        noise: &Tensor,
        capture: &StepSelection,
    ) -> Result<GrootSample> {
        self.sample_guided(inputs, encoded, noise, capture, None)
    }

    /// [`Groot::sample_encoded`] with every velocity guided toward `rtc`'s remainder (real-time
    /// chunking on GR00T's flow; lerobot 0.5.1 has none for N1.5: see `vla_core::rtc`).
    pub fn sample_guided(
        &self,
        inputs: &GrootInputs,
        encoded: &Encoded,
        noise: &Tensor,
        capture: &StepSelection,
        rtc: Option<&RtcGuide>,
    ) -> Result<GrootSample> {
        let head = self.action_head.config();
        let want = [head.action_horizon, head.action_dim];
        if noise.rank() != 3 || noise.dims()[0] == 0 || noise.dims()[1..] != want {
            return Err(PolicyError::Input(format!(
                "noise is {:?}, expected [B, {}, {}]",
                noise.dims(),
                want[0],
                want[1]
            )));
        }
        let layers = self.action_head.embodied(inputs.embodiment)?;
        let state = Tensor::from_vec(
            inputs.state.clone(),
            (1, 1, head.max_state_dim),
            &self.device,
        )?;
        let dit = self.action_head.dit.config();
        let field = DitField {
            head: &self.action_head,
            layers: &layers,
            state_token: self.action_head.state_token(&layers, &state)?,
            vl_features: &encoded.vl_features,
            is_self: (0..dit.num_layers)
                .map(|b| dit.is_self_attention(b))
                .collect(),
        };
        let steps = head.num_inference_timesteps;
        let noise = noise.to_dtype(DType::F32)?.to_device(&self.device)?;
        // Row 0 carries the capture; the other rows are further samples from the same encoding.
        let first = integrate(&field, &noise.narrow(0, 0, 1)?, steps, capture, rtc)?;
        let mut rows = vec![first.actions.clone()];
        for row in 1..noise.dims()[0] {
            let more = integrate(
                &field,
                &noise.narrow(0, row, 1)?,
                steps,
                &StepSelection::None,
                rtc,
            )?;
            rows.push(more.actions);
        }
        let started = Instant::now();
        let mut capture_time: Duration = first.captured.iter().map(|(_, r)| r.record_time).sum();
        let attention = if first.captured.is_empty() {
            None
        } else {
            Some(self.gather(
                first.captured,
                &field.is_self,
                encoded.vl_features.dims()[1],
            )?)
        };
        if attention.is_some() {
            capture_time += started.elapsed();
        }
        Ok(GrootSample {
            actions: Tensor::cat(&rows, 0)?,
            velocities: first.velocities,
            attention,
            capture_time,
        })
    }

    fn gather(
        &self,
        recorded: Vec<(usize, StepRecorder)>,
        is_self: &[bool],
        vl_tokens: usize,
    ) -> Result<GrootCapture> {
        let head = self.action_head.config();
        let flat = |blocks: &[Tensor], out: &mut Vec<f32>| -> Result<()> {
            for b in blocks {
                out.extend(b.flatten_all()?.to_vec1::<f32>()?);
            }
            Ok(())
        };
        let (mut self_attention, mut cross_attention, mut steps) =
            (Vec::new(), Vec::new(), Vec::new());
        for (step, rec) in &recorded {
            steps.push(*step);
            flat(&rec.self_blocks, &mut self_attention)?;
            flat(&rec.cross_blocks, &mut cross_attention)?;
        }
        Ok(GrootCapture {
            steps,
            heads: head.diffusion_model_cfg.num_attention_heads,
            tokens: 1 + head.num_target_vision_tokens + head.action_horizon,
            horizon: head.action_horizon,
            self_blocks: (0..is_self.len()).filter(|&b| is_self[b]).collect(),
            cross_blocks: (0..is_self.len()).filter(|&b| !is_self[b]).collect(),
            vl_tokens,
            self_attention,
            cross_attention,
        })
    }
}

/// GR00T's velocity field: the DiT over `[state | future tokens | actions]` cross-attending
/// to one observation's VL features, from t = 0 (noise) to 1 with dt = 1/steps; the model's
/// time input is the discretised timestep.
struct DitField<'a> {
    head: &'a ActionHead,
    layers: &'a Embodied,
    state_token: Tensor,
    vl_features: &'a Tensor,
    is_self: Vec<bool>,
}

impl VelocityField for DitField<'_> {
    type Observer = StepRecorder;

    fn time(&self, step: usize, steps: usize) -> (f64, f64) {
        (self.head.timestep(step) as f64, 1.0 / steps as f64)
    }

    /// GR00T's flow runs from noise at t = 0 to actions at t = 1: τ = t, x̂₁ = x_t + (1 − t)·v.
    fn rtc_position(&self, step: usize, steps: usize) -> (f64, f64) {
        let tau = step as f64 / steps as f64;
        (tau, 1.0 - tau)
    }

    fn observer(&self, capture: bool) -> Option<StepRecorder> {
        capture.then(|| StepRecorder {
            self_blocks: Vec::new(),
            cross_blocks: Vec::new(),
            is_self: self.is_self.clone(),
            record_time: Duration::ZERO,
        })
    }

    fn velocity(
        &self,
        x_t: &Tensor,
        t: f64,
        observer: &mut dyn AttentionObserver,
    ) -> Result<Tensor> {
        Ok(self.head.velocity(
            self.layers,
            &self.state_token,
            self.vl_features,
            x_t,
            t as i64,
            observer,
        )?)
    }
}
