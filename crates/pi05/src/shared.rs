//! What π0 and π0.5 share at the family seam: [`Network`] over any π model ([`PiNetwork`])
//! and [`FamilyPolicy`] over it and its [`Pipeline`] ([`PiPolicy`]), so each family crate writes
//! only what differs — its projections, its velocity, its inputs.

use std::path::Path;

use candle_core::{Device, Tensor};
use vla_core::family::{
    Encoded, FamilyPolicy, ModelInputs, ModelSample, Network, Observation, PolicySpec,
    RawModelInputs,
};
use vla_core::{Intervention, Result, SampleOptions};

use crate::prefix::PrefixInputs;
use crate::processor::Pipeline;
use crate::sampler::{sample_flow, ActionExpert};

/// A π model behind the family seam: its inputs, how it encodes them, and its expert.
pub trait PiModel: ActionExpert + Send + Sync + 'static {
    /// The family's name, as users see it.
    const NAME: &'static str;
    /// One observation as the network takes it.
    type Inputs: Send + Sync + 'static;
    /// The raw-inputs file of `vla infer --inputs`: the inputs and the noise it fixes, if any.
    fn load_inputs(&self, path: &Path) -> Result<(Self::Inputs, Option<Tensor>)>;
    /// The prefix part of the inputs (the cameras, for timing the vision tower alone).
    fn prefix_inputs(inputs: &Self::Inputs) -> &PrefixInputs;
    /// The once-per-observation part.
    fn encode(&self, inputs: &Self::Inputs) -> Result<Self::Encoded>;
    /// A robot's observation as this model's inputs, through the checkpoint's pipeline, with
    /// non-fatal warnings.
    fn prepare(
        &self,
        pipeline: &Pipeline,
        observation: &Observation,
    ) -> Result<(Self::Inputs, Vec<String>)>;
}

/// Any [`PiModel`] as a [`Network`].
pub struct PiNetwork<M>(pub M);

impl<M> std::ops::Deref for PiNetwork<M> {
    type Target = M;
    fn deref(&self) -> &M {
        &self.0
    }
}

impl<M: PiModel> Network for PiNetwork<M>
where
    M::Encoded: Send + Sync + 'static,
{
    fn family(&self) -> &'static str {
        M::NAME
    }

    fn chunk_size(&self) -> usize {
        self.0.config().chunk_size
    }

    fn action_width(&self) -> usize {
        self.0.config().max_action_dim
    }

    fn num_steps(&self) -> usize {
        self.0.config().num_inference_steps
    }

    fn image_size(&self) -> usize {
        self.0.config().vision.image_size
    }

    fn device(&self) -> &Device {
        &self.0.core().device
    }

    fn encode_passes(&self) -> usize {
        self.0.core().prefix_passes()
    }

    /// The camera slots and the language; π0's state key (one column between the language
    /// and the actions) is not drawn.
    fn context_keys(&self) -> (Vec<String>, &'static str) {
        let cameras = self.0.config().cameras.iter();
        let names = cameras.map(|c| c.short_name().to_string()).collect();
        (names, "vision | language")
    }

    fn load_inputs(&self, path: &Path) -> Result<RawModelInputs> {
        let (inputs, noise) = self.0.load_inputs(path)?;
        Ok(RawModelInputs {
            inputs: ModelInputs::new(inputs),
            noise,
        })
    }

    fn embed_images(&self, inputs: &ModelInputs) -> Result<()> {
        let inputs = M::prefix_inputs(inputs.get::<M::Inputs>(M::NAME)?);
        self.0.core().paligemma.embed_images(inputs)?;
        Ok(())
    }

    fn encode(&self, inputs: &ModelInputs) -> Result<Encoded> {
        let encoded = self.0.encode(inputs.get::<M::Inputs>(M::NAME)?)?;
        Ok(Encoded::new(encoded))
    }

    /// Both families' language keys are the prefix's, so both interventions apply.
    fn check_intervention(&self, _: Option<&Intervention>) -> Result<()> {
        Ok(())
    }

    fn sample(
        &self,
        encoded: &Encoded,
        noise: &Tensor,
        options: &SampleOptions,
    ) -> Result<ModelSample> {
        let encoded = encoded.get::<M::Encoded>(M::NAME)?;
        let sample = sample_flow(&self.0, encoded, noise, options)?;
        Ok(ModelSample {
            actions: sample.actions,
            attention: sample.attention,
            extra_attention: Vec::new(),
            capture_time: sample.capture_time,
        })
    }
}

/// A π model with its [`Pipeline`]: the family seam's [`FamilyPolicy`] for π0 and π0.5, which
/// differ only in how an observation becomes the model's inputs ([`PiModel::prepare`]).
pub struct PiPolicy<M> {
    model: PiNetwork<M>,
    pipeline: Pipeline,
}

impl<M> PiPolicy<M> {
    pub fn new(model: M, pipeline: Pipeline) -> Self {
        Self {
            model: PiNetwork(model),
            pipeline,
        }
    }
}

impl<M: PiModel> FamilyPolicy for PiPolicy<M>
where
    M::Encoded: Send + Sync + 'static,
{
    fn network(&self) -> &dyn Network {
        &self.model
    }

    fn spec(&self) -> &PolicySpec {
        self.pipeline.spec()
    }

    fn prepare(&self, observation: &Observation) -> Result<(ModelInputs, Vec<String>)> {
        let (inputs, warnings) = self.model.prepare(&self.pipeline, observation)?;
        Ok((ModelInputs::new(inputs), warnings))
    }

    fn to_robot(&self, row: &[f32], observation: &Observation) -> Result<Vec<f32>> {
        self.pipeline.to_robot(row, observation)
    }

    fn to_model(&self, actions: &[f32], observation: &Observation) -> Result<Vec<f32>> {
        self.pipeline.to_model(actions, observation)
    }
}
