//! Bounded load test: 4 clients × 20 requests at once on loopback. Checks that
//! every reply belongs to its request (the id travels in the state and comes
//! back in the actions) and prints latency percentiles (never asserted).

mod common;

use common::*;
use std::time::{Duration, Instant};
use vla_server::FakePolicy;

const CLIENTS: usize = 4;
const REQUESTS: usize = 20;

#[test]
fn concurrent_clients_are_queued_and_get_their_own_replies() {
    let policy = FakePolicy {
        delay: Duration::from_millis(2),
        ..small_policy()
    };
    let srv = start(policy, |_| {});
    let addr = srv.addr;
    let threads: Vec<_> = (0..CLIENTS)
        .map(|c| {
            std::thread::spawn(move || {
                let (mut ws, _) = connect(addr);
                let mut lat = Vec::with_capacity(REQUESTS);
                for r in 0..REQUESTS {
                    let id = (c * 1000 + r) as f32;
                    let t = Instant::now();
                    let reply = infer(&mut ws, obs(8, 8, &state(id), "").encode());
                    lat.push(t.elapsed());
                    let (shape, acts) = actions(&reply);
                    assert_eq!(shape, vec![10, 7]);
                    for step in 0..10 {
                        let got = acts[step * 7];
                        let want = id + 0.01 * step as f32;
                        assert!(
                            (got - want).abs() < 1e-3,
                            "client {c} request {r}: step {step} got {got}, want {want}"
                        );
                    }
                }
                lat
            })
        })
        .collect();
    let mut lat: Vec<Duration> = threads
        .into_iter()
        .flat_map(|t| t.join().expect("client thread"))
        .collect();
    let stats = srv.stop();
    assert_eq!(lat.len(), CLIENTS * REQUESTS);
    assert_eq!(
        stats.replies.load(std::sync::atomic::Ordering::Relaxed) as usize,
        CLIENTS * REQUESTS
    );
    lat.sort();
    let pct = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize].as_secs_f64() * 1e3;
    println!(
        "load: {CLIENTS} clients x {REQUESTS} requests (2 ms fake inference): p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        pct(0.5),
        pct(0.9),
        pct(0.99),
        pct(1.0)
    );
}
