//! π0 behind the family seam of `vla-core`: its network (a [`PiNetwork`]), its robot pipeline
//! (`processor.rs`) and how its checkpoints are recognised ([`FAMILY`]).

use std::path::Path;

use candle_core::Tensor;
use vla_core::family::{Family, FamilyPolicy, LoadOptions, Observation};
use vla_core::Result;
use vla_pi05::{ActionExpert, PiModel, PiNetwork, PiPolicy, Pipeline, PrefixInputs};

use crate::config::{self, is_pi0};
use crate::inputs::{Pi0Inputs, RawInputs};
use crate::model::{Pi0, FAMILY_NAME as NAME};
use crate::processor::prepare;
use crate::suffix::Pi0Encoded;

/// π0 claims lerobot's `"type": "pi0"`.
pub const FAMILY: Family = Family {
    name: NAME,
    claims: is_pi0,
    load_network: |dir, _, precision, device| {
        Ok(Box::new(PiNetwork(Pi0::load(dir, precision, device)?)))
    },
    // The pipeline's files first (a missing tokenizer is reported before the weights load).
    load_policy: |dir, options: &LoadOptions, precision, device| {
        let (pipeline, warnings) = Pipeline::load(dir, options, &config::read(dir)?, NAME)?;
        let policy = PiPolicy::new(Pi0::load(dir, precision, device)?, pipeline);
        Ok((Box::new(policy) as Box<dyn FamilyPolicy>, warnings))
    },
};

impl PiModel for Pi0 {
    const NAME: &'static str = NAME;
    type Inputs = Pi0Inputs;

    fn load_inputs(&self, path: &Path) -> Result<(Pi0Inputs, Option<Tensor>)> {
        let raw = RawInputs::load(path, self.config().max_state_dim, &self.core.device)?;
        Ok((raw.inputs, raw.noise))
    }

    fn prefix_inputs(inputs: &Pi0Inputs) -> &PrefixInputs {
        &inputs.prefix
    }

    fn encode(&self, inputs: &Pi0Inputs) -> Result<Pi0Encoded> {
        Pi0::encode(self, inputs)
    }

    fn prepare(
        &self,
        pipeline: &Pipeline,
        observation: &Observation,
    ) -> Result<(Pi0Inputs, Vec<String>)> {
        prepare(self, pipeline, observation)
    }
}
