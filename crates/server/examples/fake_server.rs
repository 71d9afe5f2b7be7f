//! Serve the deterministic fake policy, for driving real openpi clients:
//!
//!     cargo run -p vla-server --example fake_server -- --port 8000
//!     tools/openpi_client/drive_server.py --port 8000
//!
//! Flags: --host H (127.0.0.1), --port P (8000; 0 = ephemeral, the bound port is
//! printed as `listening on ws://ADDR`), --image-size N (224), --delay-ms N (0),
//! --max-message-bytes N (64 MiB), --max-pending-requests N (16).

use std::time::Duration;
use vla_server::{FakePolicy, ServeConfig, Server, ShutdownHandle};

fn main() {
    if let Err(e) = run() {
        eprintln!("fake_server: {e}");
        std::process::exit(2);
    }
}

fn run() -> Result<(), String> {
    let mut config = ServeConfig::new("127.0.0.1", 8000);
    let mut policy = FakePolicy::default();
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut val = || args.next().ok_or_else(|| format!("{flag} needs a value"));
        let num = |s: String| {
            s.parse::<u64>()
                .map_err(|e| format!("bad number {s:?}: {e}"))
        };
        match flag.as_str() {
            "--host" => config.host = val()?,
            "--port" => config.port = num(val()?)?.try_into().map_err(|_| "port out of range")?,
            "--image-size" => {
                let n = num(val()?)? as usize;
                policy.image_size = (n, n);
            }
            "--delay-ms" => policy.delay = Duration::from_millis(num(val()?)?),
            "--max-message-bytes" => config.max_message_bytes = num(val()?)? as usize,
            "--max-pending-requests" => config.max_pending_requests = num(val()?)? as usize,
            "-h" | "--help" => {
                println!("usage: fake_server [--host H] [--port P] [--image-size N] [--delay-ms N] [--max-message-bytes N] [--max-pending-requests N]");
                return Ok(());
            }
            other => return Err(format!("unknown flag {other}")),
        }
    }
    let shutdown = ShutdownHandle::new();
    shutdown
        .install_signal_handler()
        .map_err(|e| e.to_string())?;
    let server = Server::bind(config).map_err(|e| e.to_string())?;
    println!("listening on ws://{}", server.local_addr());
    let stats = server.run(policy, &shutdown).map_err(|e| e.to_string())?;
    println!(
        "stopped: {} connections, {} replies, {} rejected ({} busy)",
        stats.connections.into_inner(),
        stats.replies.into_inner(),
        stats.rejected.into_inner(),
        stats.busy.into_inner()
    );
    Ok(())
}
