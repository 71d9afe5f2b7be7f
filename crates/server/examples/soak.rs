//! The long soak of the server (`tools/soak/run.sh` runs it; `tests/soak.rs` is the short one
//! in CI): well-behaved and faulty clients against the fake policy in this process, on
//! loopback, for `--duration-s`. Prints the figures; exits 1 if a reply was lost or crossed, a
//! fault was answered wrongly, RSS grew past `--max-rss-growth-kb` after the warm-up, a thread
//! was left behind or the server stopped serving.
//!
//!     cargo run --release -p vla-server --example soak -- --duration-s 300
//!
//! Flags: --duration-s N (60), --clients N (4), --faulty-clients N (4), --seed N (1),
//! --delay-ms N (1, the fake inference time), --warm-up-s N (10), --max-rss-growth-kb N
//! (16384), --progress-s N (30).

#[path = "../tests/soak/driver.rs"]
mod driver;

use std::time::Duration;

fn main() {
    match run() {
        Ok(true) => {}
        Ok(false) => std::process::exit(1),
        Err(e) => {
            eprintln!("soak: {e}");
            std::process::exit(2);
        }
    }
}

fn run() -> Result<bool, String> {
    let mut config = driver::SoakConfig {
        duration: Duration::from_secs(60),
        clients: 4,
        faulty_clients: 4,
        seed: 1,
        infer_delay: Duration::from_millis(1),
        warm_up: Duration::from_secs(10),
        progress_every: Some(Duration::from_secs(30)),
    };
    let mut max_growth_kb = 16 * 1024;
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let value = args
            .next()
            .ok_or_else(|| format!("{flag} needs a value (see --help)"))?;
        let num = value
            .parse::<u64>()
            .map_err(|e| format!("{flag}: bad number {value:?}: {e}"));
        match flag.as_str() {
            "--duration-s" => config.duration = Duration::from_secs(num?),
            "--clients" => config.clients = num? as usize,
            "--faulty-clients" => config.faulty_clients = num? as usize,
            "--seed" => config.seed = num?,
            "--delay-ms" => config.infer_delay = Duration::from_millis(num?),
            "--warm-up-s" => config.warm_up = Duration::from_secs(num?),
            "--max-rss-growth-kb" => max_growth_kb = num? as i64,
            "--progress-s" => config.progress_every = Some(Duration::from_secs(num?)),
            "-h" | "--help" => {
                println!("usage: soak [--duration-s N] [--clients N] [--faulty-clients N] [--seed N] [--delay-ms N] [--warm-up-s N] [--max-rss-growth-kb N] [--progress-s N]");
                return Ok(true);
            }
            other => return Err(format!("unknown flag {other} (see --help)")),
        }
    }
    let report = driver::run(config);
    println!("{}", report.summary());
    let problems = report.problems(max_growth_kb);
    for p in &problems {
        println!("FAIL: {p}");
    }
    Ok(problems.is_empty())
}
