//! Errors surface on the next step, shutdown joins the thread, bad configs
//! are rejected.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use autohorizon::{
    ActionSource, AsyncRunner, ChunkPolicy, ChunkRequest, HorizonError, IgnoreGuide, Overlap,
    PredictedChunk, RealtimeConfig, RealtimeError, StartError, Strategy,
};

use crate::harness::{
    assert_close, camera_fails_on_call_1, nan_on_call_1, panics_on_call_1, static_h, threshold,
    FakeError, Harness, Setup, WAIT,
};

#[test]
fn policy_errors_surface_on_the_next_step_and_the_runner_recovers() {
    // θ = 1 requests whenever nothing is in flight. Call 1 (sent at tick 1,
    // released for tick 2) fails: step 2 returns the error without taking an
    // action; the retried step 2 executes ts 1 and sends a new request.
    let mut h = Setup::new(6).script(camera_fails_on_call_1).start(
        static_h(6),
        threshold(1.0, Overlap::LatestOnly),
        &[1, 1, 1],
    );
    h.step();
    h.step();
    let err = h.try_step().unwrap_err();
    assert!(
        matches!(err, RealtimeError::Policy(FakeError::Camera)),
        "{err}"
    );
    assert_eq!(h.runner.tick(), 2, "the failing step consumes no tick");
    let retry = h.step();
    assert_eq!(
        (retry.tick, retry.source),
        (2, ActionSource::Queue { timestep: 1 })
    );
    assert!(retry.requested);
    let next = h.step();
    assert!(next.arrived && next.requested);
    assert_eq!(h.runner.record().request_ticks(), &[0, 1, 2, 3]);
    assert_eq!(h.runner.record().chunks().len(), 2);
}

#[test]
fn malformed_chunks_strategy_errors_and_panics_are_errors_not_panics() {
    let mut h = Setup::new(6).script(nan_on_call_1).start(
        static_h(6),
        threshold(1.0, Overlap::Average),
        &[1, 1],
    );
    h.step();
    h.step();
    let err = h.try_step().unwrap_err();
    assert!(
        matches!(err, RealtimeError::NonFiniteAction { row: 2, col: 0 }),
        "{err}"
    );

    // AutoHorizon needs attention, which this fake never attaches.
    let mut h = Setup::new(6).start(
        "autohorizon".parse::<Strategy>().unwrap(),
        RealtimeConfig::autohorizon(),
        &[1],
    );
    h.step();
    let err = h.try_step().unwrap_err();
    assert!(
        matches!(err, RealtimeError::Strategy(HorizonError::MissingAttention)),
        "{err}"
    );
    assert_eq!(
        h.calls(1)[0].request,
        ChunkRequest {
            capture_step: Some(2),
            samples: 1
        }
    );

    // A panicking policy: every later step says the thread is gone.
    let mut h = Setup::new(6).script(panics_on_call_1).start(
        static_h(6),
        threshold(1.0, Overlap::Average),
        &[1, 1],
    );
    h.step();
    h.step();
    assert!(matches!(h.try_step(), Err(RealtimeError::WorkerDied)));
    assert!(matches!(h.try_step(), Err(RealtimeError::WorkerDied)));
    drop(h); // joining a panicked thread must not panic
}

#[test]
fn dropping_the_runner_joins_the_policy_thread() {
    // With a result still held: dropping the gate unblocks the fake, then the
    // runner's drop joins the thread, which drops the policy.
    let mut h = Setup::new(4).start(static_h(4), RealtimeConfig::autohorizon(), &[]);
    h.step();
    let dropped = Arc::clone(&h.dropped);
    assert!(!dropped.load(Ordering::SeqCst));
    drop(h);
    assert!(
        dropped.load(Ordering::SeqCst),
        "policy not dropped: thread not joined"
    );

    // shutdown() hands the policy and strategy back.
    let h = Setup::new(4).start(static_h(3), RealtimeConfig::autohorizon(), &[]);
    let Harness { gate, runner, .. } = h;
    drop(gate);
    let (policy, strategy) = runner.shutdown().unwrap();
    assert_eq!((policy.calls, strategy.horizon()), (0, 3));
}

#[test]
fn invalid_configs_are_rejected_and_overlaps_parse() {
    for t in [1.5, -0.1, f64::NAN] {
        let started = AsyncRunner::new(
            IgnoreGuide(Instant(0)),
            static_h(4),
            threshold(t, Overlap::Average),
        );
        assert!(
            matches!(started, Err(StartError::ThresholdOutOfRange { .. })),
            "threshold {t} accepted"
        );
    }
    let config = RealtimeConfig::autohorizon().with_delay_window(0);
    assert!(matches!(
        config.validate(),
        Err(StartError::ZeroDelayWindow)
    ));
    for overlap in Overlap::ALL {
        assert_eq!(overlap.name().parse::<Overlap>().unwrap(), overlap);
    }
    assert!("mean".parse::<Overlap>().is_err());
}

#[derive(Debug, thiserror::Error)]
#[error("never")]
struct Never;

/// A plain synchronous policy that answers at once.
struct Instant(usize);

impl ChunkPolicy for Instant {
    type Observation = u32;
    type Error = Never;
    fn predict(&mut self, _: &u32, _: &ChunkRequest) -> Result<PredictedChunk, Never> {
        self.0 += 1;
        let actions = (0..5).map(|i| (100 * self.0 + i) as f32).collect();
        Ok(PredictedChunk::new(actions, 5, 1))
    }
}

#[test]
fn ignore_guide_runs_a_chunk_policy() {
    let mut runner = AsyncRunner::new(
        IgnoreGuide(Instant(0)),
        static_h(5),
        threshold(0.5, Overlap::LatestOnly),
    )
    .unwrap();
    assert_eq!(runner.step(0).unwrap().action, None);
    assert!(runner.wait_ready(WAIT));
    let out = runner.step(1).unwrap();
    assert!(out.arrived);
    assert_close(&out.action.unwrap(), &[100.0], "first action");
}
