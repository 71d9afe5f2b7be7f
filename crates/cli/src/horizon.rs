//! `vla horizon`: AutoHorizon on an attention file, without the model.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use autohorizon::alg::{autohorizon_from_capture, autohorizon_from_matrix, AutoHorizonConfig};
use autohorizon::attention::CaptureShape;

use crate::npy;

#[derive(clap::Args)]
pub struct HorizonArgs {
    /// A p×p action self-attention matrix or a (layers, heads, p, keys) capture, as .npy (f32 or f64).
    #[arg(long)]
    attention: PathBuf,
    /// Entropy quantile q of the low-entropy row filter.
    #[arg(long, default_value_t = AutoHorizonConfig::DEFAULT_QUANTILE)]
    q: f64,
    /// Plateau threshold τ on the soft pointer's increments.
    #[arg(long, default_value_t = AutoHorizonConfig::DEFAULT_THRESHOLD)]
    tau: f64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: HorizonArgs) -> Result<()> {
    let array = npy::read(&args.attention)?;
    let config = AutoHorizonConfig {
        quantile: args.q,
        threshold: args.tau,
        ..AutoHorizonConfig::default()
    };
    let estimate = match array.shape.as_slice() {
        [p, q] if p == q => autohorizon_from_matrix(&array.data, *p, &config),
        [layers, heads, p, keys] => autohorizon_from_capture(
            &array.data,
            CaptureShape { layers: *layers, heads: *heads, actions: *p, keys: *keys },
            &config,
        ),
        shape => bail!(
            "{}: shape {shape:?} is neither a square p×p matrix nor a (layers, heads, p, keys) capture",
            args.attention.display()
        ),
    }
    .with_context(|| args.attention.display().to_string())?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({"horizon": estimate.horizon, "forward": estimate.forward, "backward": estimate.backward})
        );
    } else {
        println!(
            "execution horizon {} (forward {}, backward {}, of p = {})",
            estimate.horizon,
            estimate.forward,
            estimate.backward,
            estimate.prediction_horizon()
        );
    }
    Ok(())
}
