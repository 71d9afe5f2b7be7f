//! The short soak of the server (the long one: `tools/soak/run.sh`): 3 well-behaved and 3
//! faulty clients for 4 s against the fake policy. Every well-formed request must get exactly
//! its own reply, every fault kind must be injected and answered as the protocol says, RSS must
//! not grow by more than 16 MiB after a 1 s warm-up (each request carries a 12 KB image, so
//! keeping one per request of the ~3000 here would fail it; the long run sees smaller leaks),
//! every connection thread must end, and a fresh client must be served afterwards.

#[path = "soak/driver.rs"]
mod driver;

use std::time::Duration;

#[test]
fn soak_with_faults_loses_and_crosses_nothing() {
    let report = driver::run(driver::SoakConfig {
        duration: Duration::from_secs(4),
        clients: 3,
        faulty_clients: 3,
        seed: 1,
        infer_delay: Duration::from_millis(1),
        warm_up: Duration::from_secs(1),
        progress_every: None,
    });
    println!("{}", report.summary());
    let problems = report.problems(16 * 1024);
    assert!(
        problems.is_empty(),
        "{}\n{}",
        report.summary(),
        problems.join("\n")
    );
    assert!(report.tally.requests > 100, "{}", report.summary());
}
