//! `vla horizon`: AutoHorizon on an attention file, without the model — a `.npy` matrix or
//! capture, or the safetensors file `vla infer --dump-attention` writes.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use autohorizon::alg::{autohorizon_from_capture, autohorizon_from_matrix, AutoHorizonConfig};
use autohorizon::attention::CaptureShape;

use crate::npy;
use crate::output::{CAPTURED_STEPS_KEY, DUMP_TENSOR};

#[derive(clap::Args)]
pub struct HorizonArgs {
    /// A p×p action self-attention matrix or a (layers, heads, p, keys) capture, as .npy (f32 or
    /// f64), or what `vla infer --dump-attention` wrote (.safetensors).
    #[arg(long)]
    attention: PathBuf,
    /// The denoising step to read from a `--dump-attention` file (AutoHorizon's capture step by
    /// default).
    #[arg(long, default_value_t = AutoHorizonConfig::DEFAULT_CAPTURE_STEP)]
    step: usize,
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
    let array = if is_safetensors(&args.attention) {
        read_dump(&args.attention, args.step)?
    } else {
        npy::read(&args.attention)?
    };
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

/// `.safetensors` by name, or by content: an 8-byte header length, then `{`.
fn is_safetensors(path: &Path) -> bool {
    if path.extension().is_some_and(|e| e == "safetensors") {
        return true;
    }
    let mut head = [0u8; 9];
    std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
        .is_ok()
        && head[8] == b'{'
}

/// The (layers, heads, p, keys) capture of denoising step `step` from a `--dump-attention` file.
fn read_dump(path: &Path, step: usize) -> Result<npy::NpyArray> {
    let shown = path.display();
    let bytes = std::fs::read(path).with_context(|| format!("{shown}: cannot read"))?;
    let (_, metadata) = safetensors::SafeTensors::read_metadata(&bytes)
        .with_context(|| format!("{shown}: not a valid safetensors file"))?;
    let file = safetensors::SafeTensors::deserialize(&bytes)
        .with_context(|| format!("{shown}: not a valid safetensors file"))?;
    let tensor = file.tensor(DUMP_TENSOR).with_context(|| {
        format!("{shown}: no `{DUMP_TENSOR}` tensor (write one with vla infer --dump-attention)")
    })?;
    if tensor.dtype() != safetensors::Dtype::F32 {
        bail!(
            "{shown}: `{DUMP_TENSOR}` is {:?}, expected F32",
            tensor.dtype()
        );
    }
    let &[steps, layers, heads, p, keys] = tensor.shape() else {
        bail!(
            "{shown}: `{DUMP_TENSOR}` has shape {:?}, expected (steps, layers, heads, chunk, keys)",
            tensor.shape()
        );
    };
    let captured: Vec<usize> = metadata
        .metadata()
        .as_ref()
        .and_then(|m| m.get(CAPTURED_STEPS_KEY))
        .and_then(|s| serde_json::from_str(s).ok())
        .with_context(|| {
            format!(
                "{shown}: no `{CAPTURED_STEPS_KEY}` metadata saying which denoising steps it holds"
            )
        })?;
    if captured.len() != steps {
        bail!(
            "{shown}: `{CAPTURED_STEPS_KEY}` lists {} steps but `{DUMP_TENSOR}` holds {steps}",
            captured.len()
        );
    }
    let Some(index) = captured.iter().position(|&s| s == step) else {
        bail!(
            "{shown}: denoising step {step} was not captured (captured: {captured:?}); pass --step"
        );
    };
    let per_step = layers * heads * p * keys;
    let data: Vec<f32> = tensor.data()[index * per_step * 4..(index + 1) * per_step * 4]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok(npy::NpyArray {
        shape: vec![layers, heads, p, keys],
        data,
    })
}
