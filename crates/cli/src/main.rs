//! `vla` — π0.5 inference, execution horizons, benchmarks and a policy server.

mod bench;
mod checkpoint_args;
mod horizon;
mod infer;
mod model_source;
mod npy;
mod output;
mod picture;
mod rtc_args;
mod serve;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "vla",
    version,
    about = "π0.5 inference with AutoHorizon, natively in Rust"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once at start; boxing the larger argument structs would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Predict one action chunk and its execution horizon.
    Infer(infer::InferArgs),
    /// Execution horizon of a captured attention matrix (AutoHorizon, Alg. 1).
    Horizon(horizon::HorizonArgs),
    /// Serve the policy over openpi's websocket protocol.
    Serve(serve::ServeArgs),
    /// Measure chunk latency, capture overhead, memory and load time.
    Bench(bench::BenchArgs),
}

impl Command {
    /// The precision the command runs the model in, if it runs one.
    fn precision(&self) -> Option<vla_core::Precision> {
        match self {
            Command::Infer(args) => Some(args.precision),
            Command::Serve(args) => Some(args.precision),
            Command::Bench(args) => Some(args.precision),
            Command::Horizon(_) => None,
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Warnings of the libraries (the server's dropped connections, refused frames) to stderr;
    // RUST_LOG overrides the level.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    // A mistyped kernel cap must not silently run the fastest kernels instead.
    if let Err(reason) = vla_backbone::cpu_cap() {
        eprintln!("error: {reason}");
        return ExitCode::FAILURE;
    }
    if let Some(warning) = cli
        .command
        .precision()
        .and_then(|p| p.slowdown_warning(vla_core::cpu_level()))
    {
        eprintln!("warning: {warning}");
    }
    vla_core::retain_freed_buffers();
    let result = match cli.command {
        Command::Infer(args) => infer::run(args),
        Command::Horizon(args) => horizon::run(args),
        Command::Serve(args) => serve::run(args),
        Command::Bench(args) => bench::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            // One line: the chain of causes, outermost first.
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}
