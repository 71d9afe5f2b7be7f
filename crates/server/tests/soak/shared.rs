//! What the soak's clients share: where the server is, what its replies must be, and the
//! tallies the report is made of.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use vla_server::FakePolicy;

/// Everything the clients share: where the server is, what to expect, and the tallies.
pub struct Shared {
    pub addr: SocketAddr,
    pub policy: FakePolicy,
    pub seed: u64,
    pub max_message_bytes: usize,
    end: Instant,
    requests: AtomicU64,
    replies: AtomicU64,
    faults: Mutex<BTreeMap<&'static str, u64>>,
    failures: Mutex<(u64, Vec<String>)>,
    latency: Mutex<Histogram>,
}

/// The tallies at one moment.
#[derive(Debug, Clone, Default)]
pub struct Tally {
    /// Well-formed requests whose reply a client waited for.
    pub requests: u64,
    /// Of those, replies that were exactly the request's own.
    pub replies: u64,
    pub faults: BTreeMap<&'static str, u64>,
    /// Server misbehaviours seen by a client, and the first 20 of them.
    pub failures: u64,
    pub first_failures: Vec<String>,
    /// Well-behaved round trips, upper edges of 2 % buckets.
    pub p50_ms: f64,
    pub p99_ms: f64,
}

impl Shared {
    pub fn new(
        addr: SocketAddr,
        policy: FakePolicy,
        seed: u64,
        max_message_bytes: usize,
        duration: Duration,
    ) -> Self {
        Shared {
            addr,
            policy,
            seed,
            max_message_bytes,
            end: Instant::now() + duration,
            requests: AtomicU64::new(0),
            replies: AtomicU64::new(0),
            faults: Mutex::new(BTreeMap::new()),
            failures: Mutex::new((0, Vec::new())),
            latency: Mutex::new(Histogram::new()),
        }
    }

    pub fn tally(&self) -> Tally {
        let (failures, first_failures) =
            self.failures.lock().map(|f| f.clone()).unwrap_or_default();
        let (p50_ms, p99_ms) = self
            .latency
            .lock()
            .map(|h| (h.quantile_ms(0.5), h.quantile_ms(0.99)))
            .unwrap_or((f64::NAN, f64::NAN));
        Tally {
            requests: self.requests.load(Ordering::Relaxed),
            replies: self.replies.load(Ordering::Relaxed),
            faults: self.faults.lock().map(|f| f.clone()).unwrap_or_default(),
            failures,
            first_failures,
            p50_ms,
            p99_ms,
        }
    }

    pub fn finished(&self) -> bool {
        Instant::now() >= self.end
    }
    pub fn count_request(&self) {
        self.requests.fetch_add(1, Ordering::Relaxed);
    }
    /// An own reply; `latency` only for well-behaved round trips (a fault's pauses are its own).
    pub fn count_reply(&self, latency: Option<Duration>) {
        self.replies.fetch_add(1, Ordering::Relaxed);
        if let (Some(d), Ok(mut h)) = (latency, self.latency.lock()) {
            h.add(d);
        }
    }
    pub fn count_fault(&self, name: &'static str) {
        if let Ok(mut f) = self.faults.lock() {
            *f.entry(name).or_default() += 1;
        }
    }
    /// A server misbehaviour; the first 20 are kept verbatim.
    pub fn fail(&self, what: String) {
        if let Ok(mut f) = self.failures.lock() {
            f.0 += 1;
            if f.1.len() < 20 {
                f.1.push(what);
            }
        }
    }
}

/// Latencies in logarithmic buckets 2 % wide from 1 µs: fixed memory however long the run,
/// so the tally does not show up as RSS growth.
struct Histogram {
    counts: Vec<u64>,
}

const BUCKET_GROWTH: f64 = 1.02;

impl Histogram {
    fn new() -> Self {
        Histogram {
            counts: vec![0; 1200],
        }
    }
    fn add(&mut self, d: Duration) {
        let us = (d.as_secs_f64() * 1e6).max(1.0);
        let i = (us.ln() / BUCKET_GROWTH.ln()) as usize;
        let last = self.counts.len() - 1;
        self.counts[i.min(last)] += 1;
    }
    /// Upper edge of the bucket holding quantile `q`, in ms.
    fn quantile_ms(&self, q: f64) -> f64 {
        let total: u64 = self.counts.iter().sum();
        let rank = ((total as f64 * q).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return BUCKET_GROWTH.powi(i as i32 + 1) / 1e3;
            }
        }
        f64::NAN
    }
}
