//! From a sampled chunk to what a horizon strategy decides on — written once, for every
//! caller: the executed actions (the mean when several samples were drawn), the captured
//! step's action self-attention when the strategy reads attention, the samples when it
//! compares them.

use std::time::{Duration, Instant};

use autohorizon::attention::{Attention, CaptureShape};
use autohorizon::strategy::{ChunkRequest, PredictedChunk};
use candle_core::Tensor;
use vla_core::family::{ModelInputs, ModelSample, Network};
use vla_core::{AttentionCapture, PolicyError, SampleOptions};

/// One observation through any family's network: encoded once, `noise`'s rows sampled from it.
pub struct SampledChunks {
    /// Each sampled chunk in the model's space (chunk × action width).
    pub rows: Vec<Vec<f32>>,
    /// The sample (its actions tensor, attention and capture time).
    pub sample: ModelSample,
    pub encode_time: Duration,
    pub sample_time: Duration,
}

/// Encodes `inputs` and samples one chunk per row of `noise` (B, chunk, action width): the one
/// path of `RobotPolicy` and of `vla infer --inputs`.
pub fn sample_chunks(
    model: &dyn Network,
    inputs: &ModelInputs,
    noise: &Tensor,
    options: &SampleOptions,
) -> Result<SampledChunks, PolicyError> {
    let started = Instant::now();
    let encoded = model.encode(inputs)?;
    let encode_time = started.elapsed();
    let started = Instant::now();
    let sample = model.sample(&encoded, noise, options)?;
    let sample_time = started.elapsed();
    let (_, chunk, width) = sample.actions.dims3()?;
    let rows = sample
        .actions
        .flatten_all()?
        .to_vec1::<f32>()?
        .chunks_exact(chunk * width)
        .map(<[f32]>::to_vec)
        .collect();
    Ok(SampledChunks {
        rows,
        sample,
        encode_time,
        sample_time,
    })
}

/// The chunk `request` asked for: `samples` are the sampled chunks (chunk × action_dim each,
/// at least one), `capture` the attention recorded while sampling them.
pub fn strategy_chunk(
    samples: Vec<Vec<f32>>,
    action_dim: usize,
    capture: Option<&AttentionCapture>,
    request: &ChunkRequest,
) -> Result<PredictedChunk, PolicyError> {
    let actions = mean_of_samples(&samples);
    let p = actions.len() / action_dim.max(1);
    let mut chunk = PredictedChunk::new(actions, p, action_dim);
    if let (Some(step), Some(capture)) = (request.capture_step, capture) {
        chunk = chunk.with_attention(horizon_attention(capture, step)?);
    }
    if request.samples > 1 {
        chunk = chunk.with_samples(samples);
    }
    Ok(chunk)
}

/// The element-wise mean of equally long samples; one sample is returned as it is.
pub fn mean_of_samples(samples: &[Vec<f32>]) -> Vec<f32> {
    match samples {
        [] => Vec::new(),
        [one] => one.clone(),
        [first, rest @ ..] => {
            let mut sum = first.clone();
            for sample in rest {
                for (s, v) in sum.iter_mut().zip(sample) {
                    *s += v;
                }
            }
            let n = samples.len() as f32;
            sum.iter_mut().for_each(|s| *s /= n);
            sum
        }
    }
}

/// One captured step as the horizon crate takes it: the (layers, heads, chunk, chunk) action
/// self-attention block — the only part Alg. 1 reads.
pub fn horizon_attention(
    capture: &AttentionCapture,
    step: usize,
) -> Result<Attention, PolicyError> {
    let weights = capture
        .action_step(step)
        .ok_or_else(|| PolicyError::Input(format!("denoising step {step} was not captured")))?;
    Ok(Attention::Capture {
        weights: weights.to_vec(),
        shape: CaptureShape {
            layers: capture.layers,
            heads: capture.heads,
            actions: capture.queries,
            keys: capture.queries,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::mean_of_samples;

    #[test]
    fn the_mean_of_samples_is_element_wise() {
        assert_eq!(mean_of_samples(&[vec![1.0, 2.0]]), vec![1.0, 2.0]);
        let mean = mean_of_samples(&[vec![1.0, 2.0], vec![3.0, 6.0], vec![2.0, 1.0]]);
        assert_eq!(mean, vec![2.0, 3.0]);
        assert!(mean_of_samples(&[]).is_empty());
    }
}
