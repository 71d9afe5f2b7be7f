//! `vla bench`: chunk latency split into vision, prefix (language model), denoising and the
//! horizon decision; attention-capture overhead; peak resident memory; cold and warm load —
//! for either model family (for GR00T the "prefix" is its backbone and VL self-attention).
//!
//! Every run executes, on the same inputs and noise: the vision tower alone, the full prefix
//! pass (vision + language model; the language model's share is the difference), the
//! denoising loop without capture and with the AutoHorizon capture (one step, every layer and
//! head) in alternating order, and Alg. 1 on the captured step. The capture overhead is the
//! paired ratio of the two denoising times inside each run, so machine noise that spans a run
//! cancels; the capture's own work (the time spent recording, timed where it happens) is
//! reported beside it, since that difference is often smaller than what the noise leaves.
//! Medians and spreads are over `--runs` runs after `--warmup` discarded ones.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use autohorizon::alg::{autohorizon_from_capture, AutoHorizonConfig};
use autohorizon::attention::CaptureShape;
use candle_core::Device;
use serde_json::{json, Value};
use vla_core::{Precision, SampleOptions, StepSelection};
use vla_robot::{Model, ModelInputs, ModelSample};

use crate::model_source;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Checkpoint directory (config.json + model.safetensors).
    #[arg(long)]
    model: String,
    /// Raw model inputs as safetensors: π0.5's image0…, image_mask0…, tokens, token_mask
    /// [, noise]; GR00T's input_ids, pixel_values, state, embodiment_id [, noise].
    #[arg(long)]
    inputs: PathBuf,
    /// GR00T only: Eagle 2.5's config.json (default: GR00T N1.5's).
    #[arg(long, value_name = "CONFIG.json")]
    eagle_config: Option<PathBuf>,
    /// Measured runs (after the warm-up).
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Discarded warm-up runs.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// f32 (parity with the reference), bf16, or auto (bf16 where this CPU's bf16 kernels are
    /// at least as fast as f32's, else f32).
    #[arg(long, default_value = "f32")]
    pub(crate) precision: Precision,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Skip the second (warm) load, e.g. when memory is short.
    #[arg(long)]
    no_warm_load: bool,
    /// cpu, or cuda (needs a build with `--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Median and spread of one quantity over the measured runs, in milliseconds.
#[derive(Debug, Clone)]
struct Stats {
    samples: Vec<f64>,
}

impl Stats {
    fn new(samples: Vec<f64>) -> Self {
        Self { samples }
    }

    fn sorted(&self) -> Vec<f64> {
        let mut s = self.samples.clone();
        s.sort_by(f64::total_cmp);
        s
    }

    fn median(&self) -> f64 {
        let s = self.sorted();
        match s.len() {
            0 => f64::NAN,
            n if n % 2 == 1 => s[n / 2],
            n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
        }
    }

    fn min(&self) -> f64 {
        self.sorted().first().copied().unwrap_or(f64::NAN)
    }

    fn max(&self) -> f64 {
        self.sorted().last().copied().unwrap_or(f64::NAN)
    }

    /// (max − min) / median, in percent.
    fn spread_pct(&self) -> f64 {
        100.0 * (self.max() - self.min()) / self.median()
    }

    fn json(&self) -> Value {
        json!({
            "median": self.median(),
            "min": self.min(),
            "max": self.max(),
            "spread_pct": self.spread_pct(),
            "samples": self.samples,
        })
    }
}

/// Peak and current resident set of this process, from /proc/self/status (bytes).
fn memory() -> (Option<u64>, Option<u64>) {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else {
        return (None, None);
    };
    let field = |name: &str| {
        status.lines().find(|l| l.starts_with(name)).and_then(|l| {
            l[name.len()..]
                .trim()
                .trim_end_matches("kB")
                .trim()
                .parse::<u64>()
                .ok()
                .map(|kb| kb * 1024)
        })
    };
    (field("VmHWM:"), field("VmRSS:"))
}

fn checkpoint_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().ends_with(".safetensors"))
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

fn device(name: &str) -> Result<Device> {
    match name {
        "cpu" => Ok(Device::Cpu),
        "cuda" => Device::new_cuda(0).context("--device cuda (build with --features cuda)"),
        other => bail!("unknown device `{other}` (use cpu or cuda)"),
    }
}

fn ms(started: Instant) -> f64 {
    started.elapsed().as_secs_f64() * 1e3
}

/// One run's measurements, milliseconds.
struct Run {
    vision: f64,
    prefix: f64,
    denoise_off: f64,
    denoise_on: f64,
    /// The capture's own work inside `denoise_on` (`Sample::capture_time`).
    capture_work: f64,
    horizon: f64,
    horizon_value: usize,
}

fn sync(device: &Device) -> Result<()> {
    device.synchronize()?;
    Ok(())
}

fn one_run(
    model: &Model,
    inputs: &ModelInputs,
    noise: &candle_core::Tensor,
    on_first: bool,
) -> Result<Run> {
    let device = model.device().clone();
    let config = AutoHorizonConfig::default();
    let step = config.capture_step;

    let started = Instant::now();
    model.embed_images(inputs)?;
    sync(&device)?;
    let vision = ms(started);

    let started = Instant::now();
    let prefix = model.encode(inputs)?;
    sync(&device)?;
    let prefix_ms = ms(started);

    let off = SampleOptions {
        num_steps: None,
        capture: StepSelection::None,
        intervention: None,
        rtc: None,
    };
    let on = SampleOptions {
        num_steps: None,
        capture: StepSelection::Steps(vec![step]),
        intervention: None,
        rtc: None,
    };
    let time_sample = |options: &SampleOptions| -> Result<(f64, ModelSample)> {
        let started = Instant::now();
        let sample = model.sample(&prefix, noise, options)?;
        sync(&device)?;
        Ok((ms(started), sample))
    };
    let (denoise_on, denoise_off, sample) = if on_first {
        let (t_on, sample) = time_sample(&on)?;
        let (t_off, _) = time_sample(&off)?;
        (t_on, t_off, sample)
    } else {
        let (t_off, _) = time_sample(&off)?;
        let (t_on, sample) = time_sample(&on)?;
        (t_on, t_off, sample)
    };

    let capture = sample
        .attention
        .context("the capture step was not captured")?;
    // The decision reads only the action-key block, which the capture keeps apart.
    let weights = capture.action_step(step).context("capture step missing")?;
    let shape = CaptureShape {
        layers: capture.layers,
        heads: capture.heads,
        actions: capture.queries,
        keys: capture.queries,
    };
    let started = Instant::now();
    let estimate = autohorizon_from_capture(weights, shape, &config)?;
    let horizon = ms(started);
    Ok(Run {
        vision,
        prefix: prefix_ms,
        denoise_off,
        denoise_on,
        capture_work: sample.capture_time.as_secs_f64() * 1e3,
        horizon,
        horizon_value: estimate.horizon,
    })
}

pub fn run(args: BenchArgs) -> Result<()> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let dir = model_source::resolve(&args.model)?;
    let device = device(&args.device)?;

    // Cold: the first load in this process (whatever the page cache holds); warm: a second
    // load right after, with the checkpoint's pages now cached.
    let started = Instant::now();
    let eagle = args.eagle_config.as_deref();
    let mut model = Model::load(&dir, eagle, args.precision, &device)?;
    let cold_ms = ms(started);
    let (peak_after_load, rss_after_load) = memory();
    let warm_ms = if args.no_warm_load {
        None
    } else {
        drop(model);
        let started = Instant::now();
        model = Model::load(&dir, eagle, args.precision, &device)?;
        Some(ms(started))
    };

    let raw = model.load_inputs(&args.inputs)?;
    let inputs = raw.inputs;
    let noise = match raw.noise {
        Some(noise) => noise.narrow(0, 0, 1)?,
        None => vla_core::noise::standard_normal(
            0,
            (1, model.chunk_size(), model.action_width()),
            &device,
        )?,
    };
    let steps = model.num_steps();

    for i in 0..args.warmup {
        one_run(&model, &inputs, &noise, i % 2 == 1)?;
    }
    let mut runs = Vec::with_capacity(args.runs);
    for i in 0..args.runs {
        runs.push(one_run(&model, &inputs, &noise, i % 2 == 1)?);
    }
    let (peak, rss) = memory();

    let col = |f: &dyn Fn(&Run) -> f64| Stats::new(runs.iter().map(f).collect());
    let vision = col(&|r| r.vision);
    let prefix_lm = col(&|r| r.prefix - r.vision);
    let prefix = col(&|r| r.prefix);
    let denoise = col(&|r| r.denoise_off);
    let denoise_step = col(&|r| r.denoise_off / steps as f64);
    let denoise_capture = col(&|r| r.denoise_on);
    let horizon = col(&|r| r.horizon);
    // A chunk as AutoHorizon runs it: prefix pass, denoising with the one captured step, Alg. 1.
    let chunk = col(&|r| r.prefix + r.denoise_on + r.horizon);
    let capture_ratio = col(&|r| r.denoise_on / r.denoise_off);
    let capture_overhead_pct =
        col(&|r| 100.0 * (r.denoise_on - r.denoise_off) / (r.prefix + r.denoise_off));
    let capture_work = col(&|r| r.capture_work);
    let capture_work_pct = col(&|r| 100.0 * r.capture_work / (r.prefix + r.denoise_off));
    let horizons: Vec<usize> = runs.iter().map(|r| r.horizon_value).collect();
    let ckpt_bytes = checkpoint_bytes(&dir);
    let threads = vla_backbone::threads();
    let kernel = vla_backbone::kernel_name(args.precision == Precision::Bf16);
    let many_rows_kernel = vla_backbone::many_rows_kernel_name(args.precision == Precision::Bf16);
    // The action expert's linear layers run one row per action of the chunk.
    let expert_kernel = vla_backbone::linear::linear_kernel_name(
        args.precision == Precision::Bf16,
        model.chunk_size(),
    );

    if args.json {
        let out = json!({
            "model": dir.display().to_string(),
            "family": model.family(),
            "inputs": args.inputs.display().to_string(),
            "precision": format!("{:?}", args.precision).to_lowercase(),
            "device": args.device,
            "kernel": kernel,
            "many_rows_kernel": many_rows_kernel,
            "action_expert_kernel": expert_kernel,
            "threads": threads,
            "runs": args.runs,
            "warmup": args.warmup,
            "denoising_steps": steps,
            "prefix_tokens_note": "masked cameras and padding tokens are dropped before the prefix pass",
            "load_ms": { "cold": cold_ms, "warm": warm_ms },
            "memory_bytes": {
                "peak_rss": peak,
                "rss_end": rss,
                "peak_rss_after_first_load": peak_after_load,
                "rss_after_first_load": rss_after_load,
                "checkpoint": ckpt_bytes,
            },
            "latency_ms": {
                "vision": vision.json(),
                "prefix_lm": prefix_lm.json(),
                "prefix": prefix.json(),
                "denoise": denoise.json(),
                "denoise_step": denoise_step.json(),
                "denoise_with_capture": denoise_capture.json(),
                "horizon": horizon.json(),
                "chunk": chunk.json(),
            },
            "capture": {
                "steps_captured": 1,
                "ratio_on_over_off": capture_ratio.json(),
                "overhead_pct_of_chunk": capture_overhead_pct.json(),
                "work_ms": capture_work.json(),
                "work_pct_of_chunk": capture_work_pct.json(),
            },
            "horizon": horizons,
        });
        println!("{out}");
        return Ok(());
    }

    let gib = |b: Option<u64>| {
        b.map_or("n/a".to_string(), |b| {
            format!("{:.2} GiB", b as f64 / (1u64 << 30) as f64)
        })
    };
    println!(
        "vla bench · {} ({}) · {:?} · kernel {} (many rows: {}; action expert: {}) · {} threads · {} runs (+{} warm-up)",
        dir.display(),
        model.family(),
        args.precision,
        kernel,
        many_rows_kernel,
        expert_kernel,
        threads,
        args.runs,
        args.warmup
    );
    println!(
        "{:<26} {:>12} {:>12} {:>12} {:>9}",
        "stage", "median ms", "min ms", "max ms", "spread"
    );
    for (name, s) in [
        ("vision", &vision),
        ("prefix (language model)", &prefix_lm),
        (&*format!("denoise ({steps} steps)"), &denoise),
        ("  per step", &denoise_step),
        ("denoise + capture", &denoise_capture),
        ("horizon decision", &horizon),
        ("chunk (AutoHorizon)", &chunk),
    ] {
        println!(
            "{:<26} {:>12.3} {:>12.3} {:>12.3} {:>8.1}%",
            name,
            s.median(),
            s.min(),
            s.max(),
            s.spread_pct()
        );
    }
    println!(
        "capture overhead: ×{:.4} of denoising (median, paired), {:+.3}% of the chunk; \
         capture's own work {:.1} ms = {:.3}% of the chunk (median)",
        capture_ratio.median(),
        capture_overhead_pct.median(),
        capture_work.median(),
        capture_work_pct.median()
    );
    println!(
        "load: cold {:.0} ms, warm {} · peak RSS {} (checkpoint {}) · horizon {:?}",
        cold_ms,
        warm_ms.map_or("skipped".into(), |w| format!("{w:.0} ms")),
        gib(peak),
        gib(Some(ckpt_bytes)),
        horizons
    );
    Ok(())
}
