//! A robot control loop embedding the engine: no Python, no async runtime.
//!
//!     cargo run --release -p vla-robot --example controller -- weights/demo weights/demo/example.png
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

    // Large per-layer buffers are reused instead of being zero-filled by the kernel anew.
    vla_robot::retain_freed_buffers();
    let policy = RobotPolicy::load(&checkpoint, None, Precision::F32, &Device::Cpu)?;
    let camera = policy
        .camera_names()
        .first()
        .cloned()
        .ok_or("checkpoint declares no camera")?;
    let strategy: Strategy = "autohorizon".parse()?;
    let mut runner = ChunkRunner::new(policy, strategy);

    let frame = vla_robot::load_image(&image_path)?;
    for tick in 0..60 {
        // A real controller grabs a fresh frame and reads its joint encoders here.
        let observation = Observation {
            images: vec![(camera.clone(), frame.clone())],
            prompt: "pick up the red block".into(),
            state: Some(vec![0.0; 8]),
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
