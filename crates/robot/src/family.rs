//! The model-family seam: which network a checkpoint holds, and the one interface through
//! which `vla infer --inputs`, `vla bench` and [`RobotPolicy`](crate::RobotPolicy) drive it —
//! load, read a raw-inputs file, encode the observation once, sample chunks from it with the
//! chosen steps' action self-attention captured. Each family says only how it embeds and
//! denoises (`vla_policy::Pi05`, `vla_groot::Groot`, both on `vla_policy::integrate`).

use std::path::Path;
use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use vla_groot::{Groot, GrootInputs, GrootRawInputs};
use vla_policy::{
    AttentionCapture, Intervention, Pi05, PolicyError, Precision, PrefixCache, PrefixInputs,
    RawInputs, SampleOptions,
};

type Result<T> = std::result::Result<T, PolicyError>;

/// The model families the engine runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// π0.5 (lerobot or openpi layout).
    Pi05,
    /// GR00T N1.5 (Isaac-GR00T or LeRobot layout).
    Groot,
}

impl Family {
    /// The family of the checkpoint in `dir`, from its `config.json`: lerobot's `"type":
    /// "groot"` or Isaac-GR00T's `action_head_cfg` mean GR00T; anything else (including a
    /// missing or unreadable file, which π0.5's loader then reports) means π0.5.
    pub fn of_checkpoint(dir: &Path) -> Family {
        let Ok(text) = std::fs::read_to_string(dir.join("config.json")) else {
            return Family::Pi05;
        };
        let Ok(json) = serde_json::from_str::<serde_json::Value>(&text) else {
            return Family::Pi05;
        };
        let lerobot_groot = json.get("type").and_then(|t| t.as_str()) == Some("groot");
        if lerobot_groot || json.get("action_head_cfg").is_some() {
            Family::Groot
        } else {
            Family::Pi05
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Family::Pi05 => "π0.5",
            Family::Groot => "GR00T N1.5",
        }
    }
}

/// A loaded network of either family (boxed: the structs hold every layer's handles).
pub enum Model {
    Pi05(Box<Pi05>),
    Groot(Box<Groot>),
}

/// One observation as a family's network takes it (after its preprocessing).
#[derive(Debug, Clone)]
pub enum ModelInputs {
    Pi05(PrefixInputs),
    Groot(GrootInputs),
}

/// A raw-inputs file: the network's inputs and the noise the file fixes, if any.
#[derive(Debug, Clone)]
pub struct RawModelInputs {
    pub inputs: ModelInputs,
    pub noise: Option<Tensor>,
}

/// What encoding one observation produced, reused by every sample drawn from it.
pub enum Encoded {
    Pi05(PrefixCache),
    Groot(GrootInputs, vla_groot::Encoded),
}

/// Sampled chunks, in the model's normalised action space.
#[derive(Debug, Clone)]
pub struct ModelSample {
    /// (B, chunk, action width).
    pub actions: Tensor,
    /// The captured steps' attention of the action queries, over the family's logical keys.
    pub attention: Option<AttentionCapture>,
    /// Further captured attention under its own name, for `--dump-attention`: GR00T's
    /// cross-attention to the vision-language features, (steps, blocks, heads, tokens, VL
    /// tokens).
    pub extra_attention: Vec<(String, Vec<usize>, Vec<f32>)>,
    /// Time spent recording attention (see `vla_policy::Sample::capture_time`).
    pub capture_time: Duration,
}

impl Model {
    /// Loads the checkpoint in `dir` as the network its config names. `eagle_config` is GR00T's
    /// Eagle 2.5 `config.json` (`None`: the one GR00T N1.5 ships with); π0.5 ignores it.
    pub fn load(
        dir: &Path,
        eagle_config: Option<&Path>,
        precision: Precision,
        device: &Device,
    ) -> Result<Self> {
        Ok(match Family::of_checkpoint(dir) {
            Family::Pi05 => Model::Pi05(Box::new(Pi05::load(dir, precision, device)?)),
            Family::Groot => {
                Model::Groot(Box::new(Groot::load(dir, eagle_config, precision, device)?))
            }
        })
    }

    pub fn family(&self) -> Family {
        match self {
            Model::Pi05(_) => Family::Pi05,
            Model::Groot(_) => Family::Groot,
        }
    }

    /// Actions per chunk (the prediction horizon p).
    pub fn chunk_size(&self) -> usize {
        match self {
            Model::Pi05(m) => m.config().chunk_size,
            Model::Groot(m) => m.config().action_head_cfg.action_horizon,
        }
    }

    /// The width of the model's action rows (the noise's last dimension).
    pub fn action_width(&self) -> usize {
        match self {
            Model::Pi05(m) => m.config().max_action_dim,
            Model::Groot(m) => m.config().action_head_cfg.action_dim,
        }
    }

    /// Denoising steps per chunk.
    pub fn num_steps(&self) -> usize {
        match self {
            Model::Pi05(m) => m.config().num_inference_steps,
            Model::Groot(m) => m.config().action_head_cfg.num_inference_timesteps,
        }
    }

    /// The side of the square frames the vision tower takes.
    pub fn image_size(&self) -> usize {
        match self {
            Model::Pi05(m) => m.config().vision.image_size,
            Model::Groot(m) => m.eagle_config().vision_config.image_size,
        }
    }

    pub fn device(&self) -> &Device {
        match self {
            Model::Pi05(m) => m.device(),
            Model::Groot(m) => m.device(),
        }
    }

    /// How many observations this model has encoded (prefix or backbone passes).
    pub fn encode_passes(&self) -> usize {
        match self {
            Model::Pi05(m) => m.prefix_passes(),
            Model::Groot(m) => m.encode_passes(),
        }
    }

    /// Names of the attention key blocks before the actions, for drawing: π0.5's are its
    /// cameras then the language tokens (named by the caller), GR00T's the state token and the
    /// future tokens.
    pub fn context_key_names(&self) -> Option<[&'static str; 2]> {
        match self {
            Model::Pi05(_) => None,
            Model::Groot(_) => Some(["state", "future tokens"]),
        }
    }

    /// This family's raw-inputs file (see `vla_policy::RawInputs`, `vla_groot::GrootRawInputs`).
    pub fn load_inputs(&self, path: &Path) -> Result<RawModelInputs> {
        let device = self.device();
        Ok(match self {
            Model::Pi05(_) => {
                let raw = RawInputs::load(path, device)?;
                RawModelInputs {
                    inputs: ModelInputs::Pi05(raw.prefix),
                    noise: raw.noise,
                }
            }
            Model::Groot(_) => {
                let raw = GrootRawInputs::load(path, device)?;
                RawModelInputs {
                    inputs: ModelInputs::Groot(raw.inputs),
                    noise: raw.noise,
                }
            }
        })
    }

    /// The cameras through the vision tower alone (π0.5: SigLIP and the projector for the
    /// unmasked cameras; GR00T: SigLIP and `mlp1`), for timing the vision share of a chunk.
    pub fn embed_images(&self, inputs: &ModelInputs) -> Result<()> {
        match (self, inputs) {
            (Model::Pi05(m), ModelInputs::Pi05(inputs)) => drop(m.embed_images(inputs)?),
            (Model::Groot(m), ModelInputs::Groot(inputs)) => drop(m.embed_images(inputs)?),
            _ => return Err(family_mismatch(self.family())),
        }
        Ok(())
    }

    /// The once-per-observation part: π0.5's prefix pass, GR00T's backbone and VL
    /// self-attention.
    pub fn encode(&self, inputs: &ModelInputs) -> Result<Encoded> {
        match (self, inputs) {
            (Model::Pi05(m), ModelInputs::Pi05(inputs)) => {
                Ok(Encoded::Pi05(m.encode_prefix(inputs)?))
            }
            (Model::Groot(m), ModelInputs::Groot(inputs)) => {
                Ok(Encoded::Groot(inputs.clone(), m.encode(inputs)?))
            }
            _ => Err(family_mismatch(self.family())),
        }
    }

    /// Refuses an attention intervention this network has no keys for: mask-lang and var-l
    /// edit π0.5's language keys, which GR00T's action self-attention does not have.
    pub fn check_intervention(&self, intervention: Option<&Intervention>) -> Result<()> {
        match (self, intervention) {
            (Model::Groot(_), Some(_)) => Err(PolicyError::Input(
                "attention interventions (mask-lang, var-l) edit π0.5's language keys; \
                 GR00T's action self-attention has none: drop --intervention"
                    .into(),
            )),
            _ => Ok(()),
        }
    }

    /// Chunks from `noise` (B, chunk, action width), one per row, from one encoding.
    pub fn sample(
        &self,
        encoded: &Encoded,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<ModelSample> {
        match (self, encoded) {
            (Model::Pi05(m), Encoded::Pi05(prefix)) => {
                let sample = m.sample(prefix, noise, options)?;
                Ok(ModelSample {
                    actions: sample.actions,
                    attention: sample.attention,
                    extra_attention: Vec::new(),
                    capture_time: sample.capture_time,
                })
            }
            (Model::Groot(m), Encoded::Groot(inputs, features)) => {
                self.check_intervention(options.intervention.as_ref())?;
                let steps = m.config().action_head_cfg.num_inference_timesteps;
                if options.num_steps.is_some_and(|n| n != steps) {
                    return Err(PolicyError::Input(format!(
                        "GR00T's {steps} denoising timesteps are fixed by its config \
                         (num_inference_timesteps)"
                    )));
                }
                let sample = m.sample_encoded(inputs, features, noise, &options.capture)?;
                let started = Instant::now();
                let (attention, extra_attention) = match &sample.attention {
                    None => (None, Vec::new()),
                    Some(capture) => {
                        let shape = vec![
                            capture.steps.len(),
                            capture.cross_blocks.len(),
                            capture.heads,
                            capture.tokens,
                            capture.vl_tokens,
                        ];
                        let cross = (
                            "cross_attention".to_string(),
                            shape,
                            capture.cross_attention.clone(),
                        );
                        (Some(capture.action_self_attention()), vec![cross])
                    }
                };
                Ok(ModelSample {
                    actions: sample.actions,
                    attention,
                    extra_attention,
                    capture_time: sample.capture_time + started.elapsed(),
                })
            }
            _ => Err(family_mismatch(self.family())),
        }
    }
}

fn family_mismatch(family: Family) -> PolicyError {
    PolicyError::Input(format!(
        "these inputs were prepared for another model family than this {} checkpoint",
        family.name()
    ))
}
