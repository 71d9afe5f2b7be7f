//! π0.5 behind the family seam of `vla-core`: its network ([`Network`]), its robot pipeline
//! (`processor.rs`) and how its checkpoints are recognised ([`FAMILY`]).

use std::path::Path;

use candle_core::{Device, Tensor};
use vla_core::family::{
    Encoded, Family, FamilyPolicy, LoadOptions, ModelInputs, ModelSample, Network, RawModelInputs,
};
use vla_core::{Intervention, Result, SampleOptions};

use crate::inputs::RawInputs;
use crate::model::{Pi05, FAMILY_NAME as NAME};
use crate::prefix::{PrefixCache, PrefixInputs};
use crate::processor::Pi05Policy;

/// π0.5 claims every checkpoint no other family claims: lerobot's `"type": "pi05"` and openpi's
/// five-field config have no other common mark, and its config parser says what is wrong with
/// a file that is neither.
pub const FAMILY: Family = Family {
    name: NAME,
    claims: |_| true,
    load_network: |dir, _, precision, device| Ok(Box::new(Pi05::load(dir, precision, device)?)),
    load_policy: |dir, options: &LoadOptions, precision, device| {
        let (policy, warnings) = Pi05Policy::load(dir, options, precision, device)?;
        Ok((Box::new(policy) as Box<dyn FamilyPolicy>, warnings))
    },
};

impl Network for Pi05 {
    fn family(&self) -> &'static str {
        NAME
    }

    fn chunk_size(&self) -> usize {
        self.config().chunk_size
    }

    fn action_width(&self) -> usize {
        self.config().max_action_dim
    }

    fn num_steps(&self) -> usize {
        self.config().num_inference_steps
    }

    fn image_size(&self) -> usize {
        self.config().vision.image_size
    }

    fn device(&self) -> &Device {
        Pi05::device(self)
    }

    fn encode_passes(&self) -> usize {
        self.prefix_passes()
    }

    fn context_keys(&self) -> (Vec<String>, &'static str) {
        let cameras = self.config().cameras.iter();
        let names = cameras.map(|c| c.short_name().to_string()).collect();
        (names, "vision | language")
    }

    fn load_inputs(&self, path: &Path) -> Result<RawModelInputs> {
        let raw = RawInputs::load(path, Pi05::device(self))?;
        Ok(RawModelInputs {
            inputs: ModelInputs::new(raw.prefix),
            noise: raw.noise,
        })
    }

    fn embed_images(&self, inputs: &ModelInputs) -> Result<()> {
        Pi05::embed_images(self, inputs.get::<PrefixInputs>(NAME)?)?;
        Ok(())
    }

    fn encode(&self, inputs: &ModelInputs) -> Result<Encoded> {
        let prefix = self.encode_prefix(inputs.get::<PrefixInputs>(NAME)?)?;
        Ok(Encoded::new(prefix))
    }

    fn check_intervention(&self, _: Option<&Intervention>) -> Result<()> {
        Ok(())
    }

    fn sample(
        &self,
        encoded: &Encoded,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<ModelSample> {
        let sample = Pi05::sample(self, encoded.get::<PrefixCache>(NAME)?, noise, options)?;
        Ok(ModelSample {
            actions: sample.actions,
            attention: sample.attention,
            extra_attention: Vec::new(),
            capture_time: sample.capture_time,
        })
    }
}
