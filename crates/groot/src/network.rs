//! GR00T N1.5 behind the family seam of `vla-core`: its network ([`Network`]), its robot
//! pipeline (`processor.rs`) and how its checkpoints are recognised ([`FAMILY`]).

use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};
use vla_core::family::{
    Encoded, Family, FamilyPolicy, LoadOptions, ModelInputs, ModelSample, Network, RawModelInputs,
};
use vla_core::{Intervention, PolicyError, Result, SampleOptions};

use crate::inputs::GrootRawInputs;
use crate::model::{Encoded as Features, Groot, GrootInputs, FAMILY_NAME as NAME};
use crate::processor::GrootPolicy;

/// lerobot's `"type": "groot"` or Isaac-GR00T's `action_head_cfg`.
pub const FAMILY: Family = Family {
    name: NAME,
    claims: |json| {
        json.get("type").and_then(|t| t.as_str()) == Some("groot")
            || json.get("action_head_cfg").is_some()
    },
    load_network: |dir, eagle_config, precision, device| {
        Ok(Box::new(Groot::load(dir, eagle_config, precision, device)?))
    },
    load_policy: |dir, options: &LoadOptions, precision, device| {
        let (policy, warnings) = GrootPolicy::load(dir, options, precision, device)?;
        Ok((Box::new(policy) as Box<dyn FamilyPolicy>, warnings))
    },
};

/// GR00T's encoding keeps the inputs beside the backbone's features: sampling needs its state.
struct GrootEncoded(GrootInputs, Features);

impl Network for Groot {
    fn family(&self) -> &'static str {
        NAME
    }

    fn chunk_size(&self) -> usize {
        self.config().action_head_cfg.action_horizon
    }

    fn action_width(&self) -> usize {
        self.config().action_head_cfg.action_dim
    }

    fn num_steps(&self) -> usize {
        self.config().action_head_cfg.num_inference_timesteps
    }

    fn image_size(&self) -> usize {
        self.eagle_config().vision_config.image_size
    }

    fn device(&self) -> &Device {
        Groot::device(self)
    }

    fn encode_passes(&self) -> usize {
        Groot::encode_passes(self)
    }

    fn context_keys(&self) -> (Vec<String>, &'static str) {
        (
            vec!["state".into(), "future tokens".into()],
            "state | future tokens",
        )
    }

    fn load_inputs(&self, path: &Path) -> Result<RawModelInputs> {
        let raw = GrootRawInputs::load(path, Groot::device(self))?;
        Ok(RawModelInputs {
            inputs: ModelInputs::new(raw.inputs),
            noise: raw.noise,
        })
    }

    fn embed_images(&self, inputs: &ModelInputs) -> Result<()> {
        Groot::embed_images(self, inputs.get::<GrootInputs>(NAME)?)?;
        Ok(())
    }

    fn encode(&self, inputs: &ModelInputs) -> Result<Encoded> {
        let inputs = inputs.get::<GrootInputs>(NAME)?;
        let features = Groot::encode(self, inputs)?;
        Ok(Encoded::new(GrootEncoded(inputs.clone(), features)))
    }

    /// mask-lang and var-l edit π0.5's language keys, which GR00T's action self-attention
    /// does not have.
    fn check_intervention(&self, intervention: Option<&Intervention>) -> Result<()> {
        match intervention {
            Some(_) => Err(PolicyError::Input(
                "attention interventions (mask-lang, var-l) edit π0.5's language keys; \
                 GR00T's action self-attention has none: drop --intervention"
                    .into(),
            )),
            None => Ok(()),
        }
    }

    fn sample(
        &self,
        encoded: &Encoded,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<ModelSample> {
        let GrootEncoded(inputs, features) = encoded.get::<GrootEncoded>(NAME)?;
        self.check_intervention(options.intervention.as_ref())?;
        let steps = self.config().action_head_cfg.num_inference_timesteps;
        if options.num_steps.is_some_and(|n| n != steps) {
            return Err(PolicyError::Input(format!(
                "GR00T's {steps} denoising timesteps are fixed by its config \
                 (num_inference_timesteps)"
            )));
        }
        let sample = self.sample_guided(
            inputs,
            features,
            noise,
            &options.capture,
            options.rtc.as_ref(),
        )?;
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
}
