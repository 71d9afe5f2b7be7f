//! Attention capture and attention interventions on the action expert.
//!
//! Capture records, for chosen denoising steps, the post-softmax weights of the action
//! queries in every expert layer and head, reported over the reference's logical key layout
//! (every image slot, every token slot, then the actions) with zeros where the engine
//! dropped a masked camera or a padding token — the weight the reference gives them.

use std::ops::Range;
use std::str::FromStr;
use std::time::{Duration, Instant};

use candle_core::{DType, Tensor};
use vla_backbone::AttentionObserver;

use crate::error::Result;

/// Which denoising steps to capture.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum StepSelection {
    #[default]
    None,
    All,
    Steps(Vec<usize>),
}

impl StepSelection {
    pub fn contains(&self, step: usize) -> bool {
        match self {
            StepSelection::None => false,
            StepSelection::All => true,
            StepSelection::Steps(steps) => steps.contains(&step),
        }
    }

    /// Adds one step (e.g. the one a horizon strategy needs) to the selection.
    pub fn with(self, step: usize) -> Self {
        match self {
            StepSelection::All => StepSelection::All,
            StepSelection::None => StepSelection::Steps(vec![step]),
            StepSelection::Steps(mut steps) => {
                if !steps.contains(&step) {
                    steps.push(step);
                    steps.sort_unstable();
                }
                StepSelection::Steps(steps)
            }
        }
    }
}

impl FromStr for StepSelection {
    type Err = String;
    /// `all`, `none`, or a comma-separated list of step indices such as `0,2,9`.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim() {
            "all" => Ok(StepSelection::All),
            "none" | "" => Ok(StepSelection::None),
            list => {
                let mut steps = list
                    .split(',')
                    .map(|item| {
                        item.trim().parse::<usize>().map_err(|_| {
                            format!(
                                "capture step `{}` is not a non-negative integer",
                                item.trim()
                            )
                        })
                    })
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                steps.sort_unstable();
                steps.dedup();
                Ok(StepSelection::Steps(steps))
            }
        }
    }
}

/// Captured weights of batch row 0, row-major (steps, layers, heads, chunk, keys).
#[derive(Debug, Clone, PartialEq)]
pub struct AttentionCapture {
    pub steps: Vec<usize>,
    pub layers: usize,
    pub heads: usize,
    pub queries: usize,
    pub keys: usize,
    pub weights: Vec<f32>,
    /// The action-key columns alone, (steps, layers, heads, chunk, chunk), copied while the
    /// rows were hot: the horizon decision reads only these, and gathering them afterwards
    /// from the full-size capture (tens of MB per step) is a pass of cache misses.
    pub action_weights: Vec<f32>,
    pub layout: KeyLayout,
}

impl AttentionCapture {
    pub fn shape(&self) -> [usize; 5] {
        [
            self.steps.len(),
            self.layers,
            self.heads,
            self.queries,
            self.keys,
        ]
    }

    /// The (layers, heads, chunk, keys) block of one captured step.
    pub fn step(&self, step: usize) -> Option<&[f32]> {
        let index = self.steps.iter().position(|&s| s == step)?;
        let block = self.layers * self.heads * self.queries * self.keys;
        Some(&self.weights[index * block..(index + 1) * block])
    }

    /// The (layers, heads, chunk, chunk) action self-attention block of one captured step.
    pub fn action_step(&self, step: usize) -> Option<&[f32]> {
        let index = self.steps.iter().position(|&s| s == step)?;
        let block = self.layers * self.heads * self.queries * self.queries;
        Some(&self.action_weights[index * block..(index + 1) * block])
    }
}

/// Edits of the action queries' attention, applied at every expert layer and step
/// (paper supplement, Tab. 9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Intervention {
    /// Weights on language keys set to 0, rows renormalised.
    MaskLanguage,
    /// Keep fraction `alpha` of each row's language mass and move the rest onto the other
    /// keys in proportion to their weights. `alpha = 1` is the unmodified model, `alpha = 0`
    /// equals [`Intervention::MaskLanguage`].
    VarL { alpha: f32 },
}

impl FromStr for Intervention {
    type Err = String;
    /// `mask-lang` or `var-l:ALPHA` with ALPHA in [0, 1].
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        if s == "mask-lang" {
            return Ok(Intervention::MaskLanguage);
        }
        if let Some(alpha) = s.strip_prefix("var-l:") {
            let alpha: f32 = alpha
                .parse()
                .map_err(|_| format!("VAR-L alpha `{alpha}` is not a number"))?;
            if !(0.0..=1.0).contains(&alpha) {
                return Err(format!("VAR-L alpha {alpha} must lie in [0, 1]"));
            }
            return Ok(Intervention::VarL { alpha });
        }
        Err(format!(
            "unknown intervention `{s}` (use mask-lang or var-l:ALPHA)"
        ))
    }
}

/// Keeps a zero denominator from turning a row that is all language into NaN.
const TINY: f64 = 1e-30;

impl Intervention {
    /// `probs` is (B, heads, queries, keys); `language` the language keys' index range.
    pub fn apply(&self, probs: &Tensor, language: &Range<usize>) -> Result<Tensor> {
        if language.is_empty() {
            return Ok(probs.clone());
        }
        let keys = probs.dims()[3];
        let is_language: Vec<f32> = (0..keys)
            .map(|k| if language.contains(&k) { 1.0 } else { 0.0 })
            .collect();
        let is_language =
            Tensor::new(is_language.as_slice(), probs.device())?.to_dtype(probs.dtype())?;
        let is_other = (1.0 - &is_language)?;
        let language_mass = probs
            .narrow(3, language.start, language.len())?
            .sum_keepdim(3)?;
        Ok(match *self {
            Intervention::MaskLanguage => {
                let kept = probs.broadcast_mul(&is_other)?;
                let row_sum = kept.sum_keepdim(3)?.clamp(TINY, f64::INFINITY)?;
                kept.broadcast_div(&row_sum)?
            }
            Intervention::VarL { alpha } => {
                // other keys gain (1 − α)·L, shared in proportion to their weights, whose
                // total is 1 − L: each is multiplied by 1 + (1 − α)·L / (1 − L).
                let other_mass = (1.0 - &language_mass)?.clamp(TINY, f64::INFINITY)?;
                let gain = ((language_mass / other_mass)? * (1.0 - alpha as f64))?;
                let other_factor = (gain + 1.0)?;
                let factor = other_factor
                    .broadcast_mul(&is_other)?
                    .broadcast_add(&(is_language * alpha as f64)?)?;
                probs.broadcast_mul(&factor)?
            }
        })
    }
}

/// The observer for one denoising step: applies the intervention, then records the weights
/// actually used when the step is captured.
pub struct StepObserver<'a> {
    pub intervention: Option<Intervention>,
    pub language: &'a Range<usize>,
    pub recorded: Option<Vec<Tensor>>,
    /// Time spent in the recording below.
    pub record_time: Duration,
}

impl AttentionObserver for StepObserver<'_> {
    fn observe(&mut self, _layer: usize, probs: Tensor) -> candle_core::Result<Tensor> {
        let probs = match &self.intervention {
            Some(intervention) => intervention
                .apply(&probs, self.language)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?,
            None => probs,
        };
        if let Some(recorded) = &mut self.recorded {
            let started = Instant::now();
            recorded.push(probs.get(0)?.to_dtype(DType::F32)?);
            self.record_time += started.elapsed();
        }
        Ok(probs)
    }
}

/// Spreads one step's per-layer weights (heads, chunk, kept + chunk) over the logical keys,
/// and keeps the action-key columns apart in `actions_out`.
pub fn scatter_step(
    per_layer: &[Tensor],
    layout: &KeyLayout,
    out: &mut Vec<f32>,
    actions_out: &mut Vec<f32>,
) -> Result<()> {
    let logical_keys = layout.logical_prefix_len;
    for layer in per_layer {
        let (heads, queries, kept_plus_chunk) = layer.dims3()?;
        let chunk = kept_plus_chunk - layout.kept_len();
        let rows = layer.flatten_all()?.to_vec1::<f32>()?;
        for row in rows.chunks_exact(kept_plus_chunk).take(heads * queries) {
            let start = out.len();
            out.resize(start + logical_keys + chunk, 0.0);
            let logical = &mut out[start..];
            for (j, &slot) in layout.kept.iter().enumerate() {
                logical[slot] = row[j];
            }
            logical[logical_keys..].copy_from_slice(&row[layout.kept_len()..]);
            actions_out.extend_from_slice(&row[layout.kept_len()..]);
        }
    }
    Ok(())
}

/// Where the prefix's kept tokens sit among all of the reference's key slots.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyLayout {
    /// Logical slots: every image slot's tokens, then every token slot.
    pub logical_prefix_len: usize,
    /// For each kept (computed) prefix token, its logical slot.
    pub kept: Vec<usize>,
    /// Kept-token indices of the language tokens (they follow the image tokens).
    pub language: Range<usize>,
    /// Logical slot ranges of each camera slot and of the token slots, for drawing.
    pub camera_slots: Vec<Range<usize>>,
    pub token_slots: Range<usize>,
}

impl KeyLayout {
    pub fn kept_len(&self) -> usize {
        self.kept.len()
    }
}
