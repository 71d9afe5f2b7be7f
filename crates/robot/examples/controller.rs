//! A robot control loop embedding the engine: no Python, no async runtime.
//!
//!     cargo run --release -p vla-robot --example controller -- weights/demo weights/demo/example.png
//!
//! The same loop runs a GR00T N1.5 checkpoint (its config says which family; GR00T takes the
//! Eagle processor directory as its tokenizer):
//!
//!     cargo run --release -p vla-robot --example controller -- \
//!         tests/fixtures/groot_tiny/lerobot weights/demo/example.png tests/fixtures/groot_tiny/eagle
//!
//! Each tick hands the controller one action; the runner re-plans when the executed prefix
//! of the current chunk (its AutoHorizon horizon) is used up.

use std::error::Error;
use std::path::PathBuf;

use vla_robot::{ChunkRunner, Device, Observation, Precision, RobotPolicy, Strategy};

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let checkpoint = PathBuf::from(args.next().unwrap_or_else(|| "weights/demo".into()));
    let image_path = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "weights/demo/example.png".into()),
    );
    let tokenizer = args.next().map(PathBuf::from);

    // Large per-layer buffers are reused instead of being zero-filled by the kernel anew.
    vla_robot::retain_freed_buffers();
    let policy = RobotPolicy::load(
        &checkpoint,
        tokenizer.as_deref(),
        Precision::F32,
        &Device::Cpu,
    )?;
    println!(
        "{} policy, cameras {:?}",
        policy.model().family(),
        policy.camera_names()
    );
    // π0.5 masks a camera it is not given; GR00T needs a frame from every camera.
    let mut cameras = policy.camera_names();
    if !policy.spec().every_camera_required {
        cameras.truncate(1);
    }
    let state_dim = policy.required_state_dim().unwrap_or(8);
    let strategy: Strategy = "autohorizon".parse()?;
    let mut runner = ChunkRunner::new(policy, strategy);

    let frame = vla_robot::load_image(&image_path)?;
    for tick in 0..60 {
        // A real controller grabs a fresh frame and reads its joint encoders here.
        // (One frame stands in for every camera given here.)
        let observation = Observation {
            images: cameras.iter().map(|c| (c.clone(), frame.clone())).collect(),
            prompt: "pick up the red block".into(),
            state: Some(vec![0.0; state_dim]),
        };
        let action = runner.step(&observation)?;
        if tick % 10 == 0 {
            println!("tick {tick:>2}: {:?}", &action[..action.len().min(4)]);
        }
    }
    let record = runner.record();
    println!("chunk horizons: {:?}", record.horizons());
    println!("horizon histogram: {:?}", record.horizon_histogram());
    println!(
        "mean joint-velocity norm: {:.3}",
        record.smoothness(0.05)?.mean_velocity_norm
    );
    Ok(())
}
