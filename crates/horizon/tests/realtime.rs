//! The asynchronous runner with a fake policy whose latencies are scripted in
//! runner ticks: it holds each result until the harness releases it, and the
//! harness waits for the reply before the step that should merge it, so every
//! test is deterministic and independent of wall time. Expected values are
//! worked out by hand in the comments.
//!
//! This file: the tick-level timeline (triggers, overlaps, late chunks,
//! delays, determinism). `realtime/errors.rs`: errors, shutdown, config.
//! `realtime/schedule.rs`: the delay-aware rule as a function.

#[path = "realtime/errors.rs"]
mod errors;
#[path = "realtime/harness.rs"]
mod harness;
#[path = "realtime/schedule.rs"]
mod schedule;

use std::sync::mpsc;
use std::time::Duration;

use autohorizon::rng::SplitMix64;
use autohorizon::{
    ActionSource, Overlap, RealtimeConfig, RealtimeRecord, Remainder, StaticHorizon, TickOutput,
};

use harness::{
    assert_close, assert_close_f64, static_h, threshold, Harness, Scripted, Setup, WAIT,
};

#[test]
fn step_never_blocks_while_the_policy_holds_its_result() {
    // The whole rollout runs on a watchdog thread: if a step waited for the
    // fake (which never releases the second result), the test times out.
    let (done_tx, done_rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut h = Setup::new(4).start(static_h(4), RealtimeConfig::autohorizon(), &[2]);
        let outs: Vec<TickOutput> = (0..40).map(|_| h.step()).collect();
        let _ = done_tx.send((outs, h.runner.record().clone(), h.runner.in_flight_since()));
    });
    let (outs, record, in_flight) = done_rx
        .recv_timeout(WAIT)
        .expect("step() blocked on the held inference");
    // Ticks 0, 1: nothing yet. Chunk 0 (0, 1, 2, 3) arrives at tick 2; e = 4,
    // d̂ = 2, e' = 4, r = 2: the request goes out at tick 4 (index 2) and is
    // never answered; the queue runs dry after tick 5 and 3 is held.
    assert_eq!(outs[0].source, ActionSource::Startup);
    assert_eq!(outs[1].action, None);
    assert!(outs[2].arrived);
    let firsts: Vec<f32> = outs[2..]
        .iter()
        .map(|o| o.action.as_ref().unwrap()[0])
        .collect();
    let mut expected = vec![0.0, 1.0, 2.0, 3.0];
    expected.resize(38, 3.0);
    assert_close(&firsts, &expected, "actions");
    assert!(outs[6..].iter().all(|o| o.source == ActionSource::Held));
    assert_eq!(in_flight, Some(4));
    assert_eq!(record.request_ticks(), &[0, 4]);
    assert_eq!(record.chunks()[0].late_ticks, 34);
    assert_eq!(record.startup_ticks(), 2);
    assert_eq!(record.ticks(), 40);
}

#[test]
fn delays_are_measured_exactly_and_estimated_as_the_window_max() {
    let script = [3, 1, 4, 1, 5, 2, 6];
    let config = RealtimeConfig::autohorizon().with_delay_window(2);
    let mut h = Setup::new(10).start(static_h(10), config, &script);
    h.run(80);
    let record = h.runner.record();
    assert_eq!(record.delays(), script.to_vec());
    let estimates: Vec<usize> = record.chunks().iter().map(|c| c.delay_estimate).collect();
    // max of the last two: 3, max(3,1), max(1,4), max(4,1), max(1,5), max(5,2), max(2,6)
    assert_eq!(estimates, vec![3, 3, 4, 4, 5, 5, 6]);
    for c in record.chunks() {
        assert_eq!(c.arrival_tick - c.request_tick, c.delay);
    }
    assert_eq!(h.runner.delay_estimate(), Some(6));
}

/// Threshold 0.5, p = 6, delays 2 and 2, chunk k row i = 10k + i.
///
/// tick 0: request (τ = 0)           tick 2: chunk 0 arrives, execute ts 0
/// tick 3: ts 1 (4/6 left)           tick 4: ts 2, 3/6 ≤ 0.5 → request (τ = 2)
/// tick 5: ts 3                      tick 6: chunk 1 (ts 2…7 = 10…15) arrives;
/// ts 2, 3 are executed → stale 2; ts 4, 5 overlap the queue's 4, 5; ts 6, 7 are new.
/// After tick 6's pop 3/6 are left → request at tick 6 (never answered).
fn overlap_rollout(overlap: Overlap) -> (Vec<f32>, Harness<StaticHorizon>) {
    let mut h = Setup::new(6).start(static_h(6), threshold(0.5, overlap), &[2, 2]);
    let actions = h.run(11);
    (actions, h)
}

#[test]
fn each_overlap_mode_merges_by_timestep_as_documented() {
    // (mode, merged ts 4, merged ts 5): worked by hand from old 4, 5 and new 12, 13.
    let cases = [
        (Overlap::WeightedAverage, 9.6, 10.6), // 0.3·4 + 0.7·12, 0.3·5 + 0.7·13
        (Overlap::LatestOnly, 12.0, 13.0),
        (Overlap::Average, 8.0, 9.0), // 0.5·4 + 0.5·12, 0.5·5 + 0.5·13
        (Overlap::Conservative, 6.4, 7.4), // 0.7·4 + 0.3·12, 0.7·5 + 0.3·13
        (Overlap::Rtc, 12.0, 13.0),   // replaces the queue
    ];
    for (overlap, ts4, ts5) in cases {
        let (actions, h) = overlap_rollout(overlap);
        // ticks: 0, 1 startup; 2…5 ts 0…3; 6, 7 merged ts 4, 5; 8, 9 ts 6, 7 = 14, 15; 10 held.
        assert!(actions[0].is_nan() && actions[1].is_nan());
        assert_close(
            &actions[2..],
            &[0.0, 1.0, 2.0, 3.0, ts4, ts5, 14.0, 15.0, 15.0],
            overlap.name(),
        );
        let record = h.runner.record();
        assert_eq!(record.request_ticks(), &[0, 4, 6], "{overlap}");
        let c1 = record.chunks()[1];
        assert_eq!(
            (
                c1.request_tick,
                c1.arrival_tick,
                c1.delay,
                c1.obs_timestep,
                c1.stale
            ),
            (4, 6, 2, 2, 2),
            "{overlap}"
        );
        // Jump at tick 6: |x6 − 2·x5 + x4| = |ts4 − 2·3 + 2|.
        assert_close_f64(c1.velocity_jump, (ts4 - 4.0).abs() as f64, overlap.name());
        assert_eq!(record.chunks()[0].velocity_jump, None);
        assert_eq!((record.chunks()[0].executed, c1.executed), (4, 4));
        assert_eq!(c1.late_ticks, 1);

        // Only RTC hands the policy the plan: rows for ts 2, 3, 4, 5 (row 0
        // executed at the request tick), and d̂ = 2.
        let calls = h.calls(3);
        assert_eq!(calls[0].guide, None);
        let expected_guide = (overlap == Overlap::Rtc).then(|| Remainder {
            actions: vec![2.0, 3.0, 4.0, 5.0],
            rows: 4,
            action_dim: 1,
            delay: 2,
        });
        assert_eq!(calls[1].guide, expected_guide, "{overlap}");
        assert_eq!(
            calls.iter().map(|c| c.obs).collect::<Vec<_>>(),
            vec![0, 4, 6]
        );
    }
}

#[test]
fn velocity_jump_is_the_norm_of_the_second_difference() {
    // 2-D actions (v, −v); same timeline as above with latest_only: ticks 4, 5, 6
    // execute (2, −2), (3, −3), (12, −12) → second difference (8, −8), norm 8·√2.
    let mut h =
        Setup::new(6)
            .dim(2)
            .start(static_h(6), threshold(0.5, Overlap::LatestOnly), &[2, 2]);
    h.run(8);
    let record = h.runner.record();
    assert_close_f64(record.chunks()[1].velocity_jump, 8.0 * 2f64.sqrt(), "jump");
    assert_eq!(record.action_dim(), Some(2));
    assert_close(
        // rows start at tick 2 (no action before): ticks 5, 6 are rows 3, 4
        &record.executed_actions()[6..10],
        &[3.0, -3.0, 12.0, -12.0],
        "rows",
    );
}

#[test]
fn threshold_rule_requests_when_the_remaining_fraction_falls_to_it() {
    // p = 8, θ = 0.25, delays 1: chunk 0 arrives at tick 1 (ts 0). After tick
    // 6's pop (ts 5) 2/8 are left → request, τ = 5. Chunk 1 arrives at tick 7
    // with ts 5 stale (7 rows, ts 6…12); after tick 11's pop (ts 10) 2/8 are
    // left → request.
    let mut h = Setup::new(8).start(
        static_h(8),
        threshold(0.25, Overlap::LatestOnly),
        &[1, 1, 1],
    );
    h.run(12);
    assert_eq!(h.runner.record().request_ticks(), &[0, 6, 11]);
    assert_eq!(h.runner.record().chunks()[1].stale, 1);

    // θ = 0: only when the queue is empty. Chunk 0 (ts 0…7) runs out at tick
    // 8 (pop ts 7) → request; arrives at tick 9 with ts 7 stale → ts 8…14,
    // which run out at tick 15.
    let mut h = Setup::new(8).start(static_h(8), threshold(0.0, Overlap::LatestOnly), &[1, 1, 1]);
    h.run(16);
    assert_eq!(h.runner.record().request_ticks(), &[0, 8, 15]);

    // θ = 1: every tick with nothing in flight.
    let mut h = Setup::new(8).start(static_h(8), threshold(1.0, Overlap::LatestOnly), &[1, 1, 1]);
    h.run(4);
    assert_eq!(h.runner.record().request_ticks(), &[0, 1, 2, 3]);
}

#[test]
fn horizon_rule_requests_delay_ticks_before_the_switch() {
    // Static(5), p = 8, delays 2, RTC. Chunk 0 arrives at tick 2 (stale 0):
    // d̂ = 2, L = 2, e' = 5, r = 3 → request at the tick executing index 3
    // (tick 5, τ = 3). Chunk 1 (ts 3…10) arrives at tick 7: ts 3, 4 stale, it
    // takes over at ts 5 = chunk 0's index e' = 5. Its plan: stale 2, L = 4,
    // e' = 5, r = 3 → request at tick 8 (its index 3 = ts 6); chunk 2 arrives
    // at tick 10 and takes over at ts 8 = chunk 1's index 5.
    let mut h = Setup::new(8).start(static_h(5), RealtimeConfig::autohorizon(), &[2, 2, 2]);
    let actions = h.run(11);
    assert_close(
        &actions[2..],
        &[0.0, 1.0, 2.0, 3.0, 4.0, 12.0, 13.0, 14.0, 22.0],
        "actions",
    );
    let record = h.runner.record();
    assert_eq!(record.request_ticks(), &[0, 5, 8]);
    let plans: Vec<(usize, usize, usize, usize)> = record
        .chunks()
        .iter()
        .map(|c| (c.arrival_tick, c.stale, c.switch_index, c.request_index))
        .collect();
    assert_eq!(plans, vec![(2, 0, 5, 3), (7, 2, 5, 3), (10, 2, 5, 3)]);
    // Chunk 0 executed exactly its horizon, nothing past it, nothing held.
    let c0 = record.chunks()[0];
    assert_eq!((c0.executed, c0.overrun, c0.late_ticks), (5, 0, 0));
    // The RTC guide at tick 5: ts 3 (executing) and the queue 4…7; d̂ = 2.
    let calls = h.calls(2);
    assert_eq!(
        calls[1].guide,
        Some(Remainder {
            actions: vec![3.0, 4.0, 5.0, 6.0, 7.0],
            rows: 5,
            action_dim: 1,
            delay: 2,
        })
    );
}

#[test]
fn a_late_chunk_runs_past_its_horizon_then_holds() {
    // Static(4), p = 6, delays 1 then 5. Chunk 0 arrives at tick 1: d̂ = 1,
    // e' = 4, r = 3 → request at tick 4 (ts 3). Expected at tick 5, it comes
    // at tick 9: ticks 5, 6 run ts 4, 5 past e' (overrun 2), ticks 7, 8 hold 5
    // (late 2). Held ticks do not advance the timestep, so chunk 1 (ts 3…8)
    // has ts 3, 4, 5 stale (3 < delay 5) and resumes at ts 6 = 13. Its plan:
    // d̂ = 5, L = 3 + 5 = 8 > p → e' = 6, r = 3 (request at once), unreachable.
    let mut h = Setup::new(6).start(static_h(4), RealtimeConfig::autohorizon(), &[1, 5]);
    let actions = h.run(13);
    assert_close(
        &actions[1..],
        &[
            0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 5.0, 5.0, 13.0, 14.0, 15.0, 15.0,
        ],
        "actions",
    );
    let record = h.runner.record();
    assert_eq!(record.request_ticks(), &[0, 4, 9]);
    let c0 = record.chunks()[0];
    assert_eq!(
        (
            c0.horizon,
            c0.switch_index,
            c0.executed,
            c0.overrun,
            c0.late_ticks
        ),
        (4, 4, 6, 2, 2)
    );
    let c1 = record.chunks()[1];
    assert_eq!(
        (
            c1.delay,
            c1.stale,
            c1.switch_index,
            c1.request_index,
            c1.reachable
        ),
        (5, 3, 6, 3, false)
    );
    assert_eq!(c1.late_ticks, 1); // tick 12
    assert_eq!(record.late_ticks(), 3);
    // |x9 − 2·x8 + x7| = |13 − 10 + 5| = 8
    assert_close_f64(c1.velocity_jump, 8.0, "jump");
}

fn record_of(sleep: Duration, overlap: Overlap) -> (Vec<TickOutput>, RealtimeRecord) {
    let script = [3, 1, 4, 1, 5, 2, 6, 2];
    let mut h = Setup::new(8).sleep(sleep).start(
        Scripted(vec![3, 8, 1, 5], 0),
        threshold(0.5, overlap),
        &script,
    );
    let outs = (0..60).map(|_| h.step()).collect();
    (outs, h.runner.record().clone())
}

#[test]
fn the_same_delay_script_gives_the_same_rollout() {
    for overlap in Overlap::ALL {
        let first = record_of(Duration::ZERO, overlap);
        // Wall time spent in the policy changes nothing: only ticks count.
        let second = record_of(Duration::from_millis(3), overlap);
        assert_eq!(first, second, "{overlap}");
        assert_eq!(first.1.delays(), vec![3, 1, 4, 1, 5, 2, 6, 2]);
    }
    // Same for the horizon trigger.
    let run = || {
        let mut h = Setup::new(8).start(
            Scripted(vec![3, 8, 1, 5], 0),
            RealtimeConfig::autohorizon(),
            &[2, 4, 1, 3, 3],
        );
        h.run(40);
        h.runner.record().clone()
    };
    assert_eq!(run(), run());
}

#[test]
fn the_runner_never_switches_before_the_delay_allows() {
    // Tiny horizons (1, 2) against delays up to 4: every plan is raised to
    // what the delay reaches, and each request goes out in the tick that
    // executes the planned request index.
    let mut rng = SplitMix64::new(11);
    let delays: Vec<usize> = (0..30).map(|_| 1 + rng.below(4) as usize).collect();
    let mut h = Setup::new(8).start(
        Scripted(vec![1, 2, 8], 0),
        RealtimeConfig::autohorizon(),
        &delays,
    );
    h.run(200);
    let chunks = h.runner.record().chunks().to_vec();
    assert_eq!(chunks.len(), delays.len());
    for pair in chunks.windows(2) {
        let (c, next) = (pair[0], pair[1]);
        let ctx = format!("{c:?} → {next:?}");
        assert!(
            c.switch_index >= (c.stale + c.delay_estimate).min(c.prediction_horizon),
            "{ctx}"
        );
        assert!(
            c.switch_index >= c.horizon.min(c.prediction_horizon),
            "{ctx}"
        );
        assert_eq!(
            next.request_tick - c.arrival_tick,
            c.request_index - c.stale,
            "{ctx}"
        );
    }
}
