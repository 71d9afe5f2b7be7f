//! π0.5 behind the family seam of `vla-core`: its network (a [`PiNetwork`]), its robot pipeline
//! (`processor.rs`) and how its checkpoints are recognised ([`FAMILY`]).

use std::path::Path;

use candle_core::Tensor;
use vla_core::family::preprocess_error;
use vla_core::family::{Family, FamilyPolicy, LoadOptions, Observation};
use vla_core::Result;

use crate::config::ModelConfig;
use crate::inputs::RawInputs;
use crate::model::{Pi05, FAMILY_NAME as NAME};
use crate::prefix::{PrefixCache, PrefixInputs};
use crate::processor::Pipeline;
use crate::shared::{PiModel, PiNetwork, PiPolicy};

/// π0.5 claims every checkpoint no other family claims: lerobot's `"type": "pi05"` and openpi's
/// five-field config have no other common mark, and its config parser says what is wrong with
/// a file that is neither.
pub const FAMILY: Family = Family {
    name: NAME,
    claims: |_| true,
    load_network: |dir, _, precision, device| {
        Ok(Box::new(PiNetwork(Pi05::load(dir, precision, device)?)))
    },
    // The pipeline's files first (a missing tokenizer is reported before the weights load).
    load_policy: |dir, options: &LoadOptions, precision, device| {
        let config = ModelConfig::from_file(&dir.join("config.json"))?;
        let (pipeline, warnings) = Pipeline::load(dir, options, &config, NAME)?;
        let policy = PiPolicy::new(Pi05::load(dir, precision, device)?, pipeline);
        Ok((Box::new(policy) as Box<dyn FamilyPolicy>, warnings))
    },
};

impl PiModel for Pi05 {
    const NAME: &'static str = NAME;
    type Inputs = PrefixInputs;

    fn load_inputs(&self, path: &Path) -> Result<(PrefixInputs, Option<Tensor>)> {
        let raw = RawInputs::load(path, self.device())?;
        Ok((raw.prefix, raw.noise))
    }

    fn prefix_inputs(inputs: &PrefixInputs) -> &PrefixInputs {
        inputs
    }

    fn encode(&self, inputs: &PrefixInputs) -> Result<PrefixCache> {
        self.encode_prefix(inputs)
    }

    fn prepare(
        &self,
        pipeline: &Pipeline,
        observation: &Observation,
    ) -> Result<(PrefixInputs, Vec<String>)> {
        prepare(self, pipeline, observation)
    }
}

/// π0.5 writes the normalised state into the prompt.
fn prepare(
    model: &Pi05,
    pipeline: &Pipeline,
    observation: &Observation,
) -> Result<(PrefixInputs, Vec<String>)> {
    let normalized = pipeline.normalized_state(observation)?;
    let tokenized = pipeline
        .tokenizer()
        .encode(&observation.prompt, &normalized)
        .map_err(preprocess_error)?;
    pipeline.prefix(observation, model.device(), tokenized)
}
