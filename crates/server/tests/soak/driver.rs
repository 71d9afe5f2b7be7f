//! Soak of the websocket server, in process on loopback, stopping by itself: well-behaved
//! clients whose every reply is checked against its own request (bit for bit: nothing lost,
//! nothing crossed) while faulty clients inject the faults of `faults.rs`. The process's RSS
//! and thread count are sampled; at the end a fresh client and `/healthz` must be served and
//! every connection thread must be gone.
//!
//! Shared by `tests/soak.rs` (a few seconds, in CI) and `examples/soak.rs` (minutes, run by
//! `tools/soak/run.sh`), included with `#[path]`.
#![allow(dead_code)]

#[path = "client.rs"]
mod client;
#[path = "faults.rs"]
mod faults;
#[path = "../../../../tests/fuzz/rng.rs"]
mod rng;
#[path = "shared.rs"]
mod shared;

use std::time::{Duration, Instant};

use shared::Shared;
use vla_server::{FakePolicy, ServeConfig, Server, ShutdownHandle};

#[derive(Debug, Clone)]
pub struct SoakConfig {
    pub duration: Duration,
    /// Well-behaved clients.
    pub clients: usize,
    /// Clients injecting faults.
    pub faulty_clients: usize,
    pub seed: u64,
    /// The fake policy's inference time.
    pub infer_delay: Duration,
    /// RSS is compared from the end of this period on (allocator arenas and thread stacks
    /// settle in it).
    pub warm_up: Duration,
    /// Print requests, faults and RSS to stderr this often (long runs).
    pub progress_every: Option<Duration>,
}

/// `VmRSS` (kB) and `Threads` of this process, from `/proc/self/status`.
pub fn rss_and_threads() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
            .unwrap_or(0)
    };
    (field("VmRSS:"), field("Threads:"))
}

#[derive(Debug)]
pub struct SoakReport {
    pub config: SoakConfig,
    pub elapsed: Duration,
    pub tally: shared::Tally,
    /// RSS (kB) with the server up and no client yet, at the end of the warm-up, its highest
    /// value after the warm-up, and at the end with every client gone.
    pub rss_start_kb: u64,
    pub rss_warm_kb: u64,
    pub rss_peak_kb: u64,
    pub rss_end_kb: u64,
    /// Threads with the server up and no client yet, and once every connection has closed.
    pub threads_start: u64,
    pub threads_end: u64,
    /// `ServeStats` at the end: connections, replies, rejected, busy.
    pub server: [u64; 4],
    /// A fresh client's request and `/healthz` after the run, both answered.
    pub served_after: Result<(), String>,
}

impl SoakReport {
    pub fn rss_growth_kb(&self) -> i64 {
        self.rss_end_kb as i64 - self.rss_warm_kb as i64
    }

    pub fn summary(&self) -> String {
        let faults: u64 = self.tally.faults.values().sum();
        let kinds: Vec<String> = self
            .tally
            .faults
            .iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect();
        format!(
            "soak: {:.0} s, {} well-behaved + {} faulty clients, fake inference {:?}, seed {}\n\
             requests {} · own replies {} · failures {}\n\
             faults {faults}: {}\n\
             latency of the well-behaved requests p50 {:.2} ms · p99 {:.2} ms (2 % buckets)\n\
             RSS start {} kB · after warm-up {} kB · peak {} kB · end {} kB · growth after warm-up {:+} kB\n\
             threads start {} · end {}\n\
             server: {} connections, {} replies, {} refused ({} busy) · served after: {}",
            self.elapsed.as_secs_f64(),
            self.config.clients,
            self.config.faulty_clients,
            self.config.infer_delay,
            self.config.seed,
            self.tally.requests,
            self.tally.replies,
            self.tally.failures,
            kinds.join(", "),
            self.tally.p50_ms,
            self.tally.p99_ms,
            self.rss_start_kb,
            self.rss_warm_kb,
            self.rss_peak_kb,
            self.rss_end_kb,
            self.rss_growth_kb(),
            self.threads_start,
            self.threads_end,
            self.server[0],
            self.server[1],
            self.server[2],
            self.server[3],
            match &self.served_after {
                Ok(()) => "yes".to_string(),
                Err(e) => e.clone(),
            }
        )
    }

    /// What went wrong, empty when the soak passed: every well-formed request answered with its
    /// own reply, every fault kind injected and answered as it must be, RSS growth after the
    /// warm-up within `rss_growth_limit_kb`, no thread left behind, the server still serving.
    pub fn problems(&self, rss_growth_limit_kb: i64) -> Vec<String> {
        let mut out: Vec<String> = self.tally.first_failures.clone();
        if self.tally.failures > self.tally.first_failures.len() as u64 {
            out.push(format!(
                "… and {} more failures",
                self.tally.failures - self.tally.first_failures.len() as u64
            ));
        }
        if self.tally.requests != self.tally.replies {
            out.push(format!(
                "{} requests but {} own replies",
                self.tally.requests, self.tally.replies
            ));
        }
        for f in faults::ALL {
            if !self.tally.faults.contains_key(f.name()) {
                out.push(format!("fault `{}` was never injected", f.name()));
            }
        }
        if self.rss_growth_kb() > rss_growth_limit_kb {
            out.push(format!(
                "RSS grew {} kB after the warm-up (limit {rss_growth_limit_kb} kB)",
                self.rss_growth_kb()
            ));
        }
        if self.threads_end > self.threads_start {
            out.push(format!(
                "{} threads at the end, {} before the clients",
                self.threads_end, self.threads_start
            ));
        }
        if let Err(e) = &self.served_after {
            out.push(format!("not served after the soak: {e}"));
        }
        out
    }
}

/// Run the soak; returns once every client and the server have stopped.
pub fn run(config: SoakConfig) -> SoakReport {
    let policy = FakePolicy {
        image_size: (64, 64),
        state_dim: 8,
        chunk_size: 10,
        action_dim: 7,
        execution_horizon: 5,
        delay: config.infer_delay,
        calls: 0,
    };
    let max_message_bytes = 256 * 1024;
    let serve = ServeConfig {
        max_message_bytes,
        handshake_timeout: Duration::from_secs(2),
        // Every client has at most one request queued at a time, but a dropped client's
        // request stays queued until run: generous, so a well-behaved request is never refused
        // (tests/limits.rs covers the refusal).
        max_pending_requests: 64,
        ..ServeConfig::new("127.0.0.1", 0)
    };
    let server = Server::bind(serve).expect("bind a loopback port");
    let addr = server.local_addr();
    let shutdown = ShutdownHandle::new();
    let stop = shutdown.clone();
    let served_policy = policy.clone();
    let server_thread = std::thread::spawn(move || server.run(served_policy, &stop));
    // the accept loop (and with it the worker) is up once a health check is answered
    let started = Instant::now();
    while faults::healthz(addr).is_err() {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "server did not start"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let (rss_start_kb, threads_start) = rss_and_threads();

    let shared = Shared::new(
        addr,
        policy,
        config.seed,
        max_message_bytes,
        config.duration,
    );
    let t0 = Instant::now();
    let (mut rss_warm_kb, mut rss_peak_kb) = (0, 0);
    std::thread::scope(|s| {
        for c in 0..config.clients {
            let shared = &shared;
            s.spawn(move || client::well_behaved(shared, c));
        }
        for c in 0..config.faulty_clients {
            let shared = &shared;
            s.spawn(move || faults::faulty(shared, 1000 + c));
        }
        std::thread::sleep(config.warm_up.min(config.duration));
        rss_warm_kb = rss_and_threads().0;
        rss_peak_kb = rss_warm_kb;
        let mut last_progress = Instant::now();
        while !shared.finished() {
            std::thread::sleep(Duration::from_millis(200));
            let (rss, threads) = rss_and_threads();
            rss_peak_kb = rss_peak_kb.max(rss);
            if let Some(every) = config.progress_every {
                if last_progress.elapsed() >= every {
                    last_progress = Instant::now();
                    let now = shared.tally();
                    eprintln!(
                        "soak: {:>5.0} s · requests {} · own replies {} · faults {} · failures {} · RSS {rss} kB · threads {threads}",
                        t0.elapsed().as_secs_f64(),
                        now.requests,
                        now.replies,
                        now.faults.values().sum::<u64>(),
                        now.failures,
                    );
                }
            }
        }
    });
    let elapsed = t0.elapsed();

    // Every connection thread must end: closes wait up to 1 s for the peer, half-open heads
    // up to the 2 s handshake timeout.
    let settle = Instant::now();
    let (mut rss_end_kb, mut threads_end) = rss_and_threads();
    while threads_end > threads_start && settle.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(100));
        (rss_end_kb, threads_end) = rss_and_threads();
    }
    let served_after = served_after(&shared);
    shutdown.trigger();
    let stats = match server_thread.join() {
        Ok(Ok(stats)) => stats,
        Ok(Err(e)) => panic!("server failed: {e}"),
        Err(_) => panic!("server thread panicked"),
    };
    let load = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
    SoakReport {
        elapsed,
        tally: shared.tally(),
        rss_start_kb,
        rss_warm_kb,
        rss_peak_kb,
        rss_end_kb,
        threads_start,
        threads_end,
        server: [
            load(&stats.connections),
            load(&stats.replies),
            load(&stats.rejected),
            load(&stats.busy),
        ],
        served_after,
        config,
    }
}

/// A fresh client's request, then `/healthz`.
fn served_after(shared: &Shared) -> Result<(), String> {
    let mut rng = rng::Rng::new(shared.seed);
    let mut ws = client::connect(shared.addr, true)?;
    let req = client::request(&shared.policy, 9999, 0, &mut rng);
    client::round_trip(shared, &mut ws, &req)?;
    faults::healthz(shared.addr)
}
