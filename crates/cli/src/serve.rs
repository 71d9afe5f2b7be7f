//! `vla serve`: the policy behind openpi's websocket protocol. The adapter (observation keys,
//! replies, seeds) is `vla_robot::OpenpiPolicy`; this file is the command line.

use std::time::Instant;

use anyhow::{Context, Result};
use vla_robot::{
    model_name, Device, Intervention, OpenpiPolicy, Precision, RobotPolicy, ServeConfig, Server,
    ShutdownHandle, Strategy,
};
use vla_server::{DEFAULT_MAX_MESSAGE_BYTES, DEFAULT_MAX_PENDING_REQUESTS};

use crate::checkpoint_args::CheckpointArgs;
use crate::model_source;
use crate::rtc_args::RtcArgs;

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Checkpoint directory (config.json + model.safetensors).
    #[arg(long)]
    model: String,
    /// Interface to bind. 127.0.0.1 keeps the robot policy off the network; use 0.0.0.0 (openpi's
    /// default) deliberately.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port; 0 picks a free one (printed in the `listening on` line).
    #[arg(long, default_value_t = vla_server::DEFAULT_PORT)]
    port: u16,
    /// autohorizon[:Q:TAU[:STEP]] | static:E | random[:SEED] | action-trigger:T | uncertainty:T[:K]
    #[arg(long, default_value = "autohorizon")]
    strategy: Strategy,
    #[command(flatten)]
    checkpoint: CheckpointArgs,
    /// f32 (parity with the reference), bf16, or auto (bf16 where this CPU's bf16 kernels are
    /// at least as fast as f32's, else f32).
    #[arg(long, default_value = "f32")]
    pub(crate) precision: Precision,
    /// Seed of the first chunk's noise; each served chunk uses the next one.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Attention intervention at every expert layer and step (π0.5): mask-lang | var-l:ALPHA,
    /// as on `vla infer`; for closed-loop runs of the paper's supplement.
    #[arg(long)]
    intervention: Option<Intervention>,
    /// Larger requests are refused (close 1009).
    #[arg(long, default_value_t = DEFAULT_MAX_MESSAGE_BYTES)]
    max_message_bytes: usize,
    /// Requests waiting for or running on the model at once; one more is refused with a reason
    /// and close 1013 (try again later) instead of queueing without limit.
    #[arg(long, default_value_t = DEFAULT_MAX_PENDING_REQUESTS)]
    max_pending_requests: usize,
    /// How real-time chunking guides a reply whose observation carries `rtc_prefix` and
    /// `rtc_delay` (lerobot's defaults).
    #[command(flatten)]
    rtc: RtcArgs,
    /// KEY=CAMERA: feed a camera from a client's own observation key (KEY= ignores the key);
    /// repeat per key. openpi's LIBERO client: `--camera-map observation/image=base_0_rgb
    /// --camera-map observation/wrist_image=left_wrist_0_rgb`.
    #[arg(long = "camera-map", value_name = "KEY=CAMERA")]
    camera_map: Vec<String>,
}

pub fn run(args: ServeArgs) -> Result<()> {
    let config = ServeConfig {
        max_message_bytes: args.max_message_bytes,
        max_pending_requests: args.max_pending_requests,
        ..ServeConfig::new(args.host.clone(), args.port)
    };
    // before the model load, which can take a minute
    config.validate()?;
    let dir = model_source::resolve(&args.model)?;
    let started = Instant::now();
    let options = args.checkpoint.load_options(&dir)?;
    let mut policy = RobotPolicy::load_with(&dir, &options, args.precision, &Device::Cpu)
        .with_context(|| format!("{}: cannot load the policy", dir.display()))?;
    for warning in policy.load_warnings() {
        eprintln!("warning: {warning}");
    }
    policy.set_seed(args.seed);
    // Refused at start, before any client connects, rather than on every request.
    policy
        .model()
        .check_intervention(args.intervention.as_ref())
        .with_context(|| format!("{}: --intervention", dir.display()))?;
    policy.intervention = args.intervention;
    policy.rtc = args.rtc.settings();
    let engine = OpenpiPolicy::new(
        policy,
        args.strategy.clone(),
        model_name(&dir),
        dir.display().to_string(),
        args.seed,
    )
    .with_camera_map(&args.camera_map)
    .map_err(anyhow::Error::msg)?;
    let load_ms = started.elapsed().as_secs_f64() * 1e3;

    let server = Server::bind(config)?;
    let shutdown = ShutdownHandle::new();
    shutdown.install_signal_handler()?;
    eprintln!("vla serve: {} loaded in {load_ms:.0} ms", engine.summary());
    eprintln!("listening on ws://{}", server.local_addr());
    let stats = server.run(engine, &shutdown)?;
    let count = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
    eprintln!(
        "vla serve: stopped after {} connection(s), {} replies, {} refused ({} busy)",
        count(&stats.connections),
        count(&stats.replies),
        count(&stats.rejected),
        count(&stats.busy)
    );
    Ok(())
}
