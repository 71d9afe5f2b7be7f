//! The chunk runner with fake policies: re-plan timing, records, metrics.

mod common;

use std::collections::BTreeMap;

use autohorizon::{
    Attention, ChunkPolicy, ChunkRequest, ChunkRunner, Decision, HorizonError, HorizonStrategy,
    PredictedChunk, RunnerError, StaticHorizon, Strategy,
};

#[derive(Debug, thiserror::Error)]
#[error("camera unplugged")]
struct CameraError;

/// Returns chunks of `p` one-dimensional actions `100·call + i`, and records
/// every observation and request it was asked to predict for.
struct CountingPolicy {
    p: usize,
    calls: usize,
    seen: Vec<(u32, ChunkRequest)>,
    fail_on_call: Option<usize>,
}

impl CountingPolicy {
    fn new(p: usize) -> Self {
        Self {
            p,
            calls: 0,
            seen: Vec::new(),
            fail_on_call: None,
        }
    }
}

impl ChunkPolicy for CountingPolicy {
    type Observation = u32;
    type Error = CameraError;

    fn predict(
        &mut self,
        obs: &u32,
        request: &ChunkRequest,
    ) -> Result<PredictedChunk, CameraError> {
        if self.fail_on_call == Some(self.calls) {
            return Err(CameraError);
        }
        self.seen.push((*obs, *request));
        let base = 100.0 * self.calls as f32;
        self.calls += 1;
        let actions: Vec<f32> = (0..self.p).map(|i| base + i as f32).collect();
        let samples = vec![actions.clone(); request.samples.max(1)];
        Ok(PredictedChunk::new(actions, self.p, 1).with_samples(samples))
    }
}

/// Hands out a fixed script of horizons, to test the runner independently of
/// any real strategy.
struct Scripted {
    horizons: Vec<usize>,
    next: usize,
}

impl HorizonStrategy for Scripted {
    fn request(&self) -> ChunkRequest {
        ChunkRequest::PLAIN
    }
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        let h = self.horizons[self.next % self.horizons.len()];
        self.next += 1;
        Ok(Decision {
            horizon: h,
            action_dim: chunk.action_dim,
            actions: chunk.actions[..h * chunk.action_dim].to_vec(),
            estimate: None,
        })
    }
}

#[test]
fn replans_exactly_when_the_prefix_is_used_up() {
    // Static(3) on p = 4: predict at ticks 0, 3, 6.
    let mut runner = ChunkRunner::new(CountingPolicy::new(4), StaticHorizon::new(3).unwrap());
    let mut out = Vec::new();
    for tick in 0..7u32 {
        out.push(runner.step(&tick).unwrap()[0]);
        let expected_calls = [1, 1, 1, 2, 2, 2, 3][tick as usize];
        assert_eq!(runner.policy().calls, expected_calls, "after tick {tick}");
    }
    // Chunk c contributes 100c + 0, 100c + 1, 100c + 2.
    assert_eq!(out, vec![0.0, 1.0, 2.0, 100.0, 101.0, 102.0, 200.0]);
    let observed: Vec<u32> = runner.policy().seen.iter().map(|(o, _)| *o).collect();
    assert_eq!(
        observed,
        vec![0, 3, 6],
        "each chunk is predicted from the tick's observation"
    );
    assert_eq!(runner.remaining_in_chunk(), 2);

    let record = runner.record();
    assert_eq!(record.horizons(), vec![3, 3, 3]);
    assert_eq!(
        record.executed_actions(),
        &[0.0, 1.0, 2.0, 100.0, 101.0, 102.0, 200.0]
    );
    assert_eq!(record.ticks(), 7);
    assert_eq!(record.action_dim(), Some(1));
    let starts: Vec<usize> = record.chunks().iter().map(|c| c.start_tick).collect();
    let executed: Vec<usize> = record.chunks().iter().map(|c| c.executed).collect();
    assert_eq!(starts, vec![0, 3, 6]);
    assert_eq!(executed, vec![3, 3, 1]);
    assert!(record.chunks().iter().all(|c| c.prediction_horizon == 4));
}

#[test]
fn varying_horizons_give_the_histogram_and_mean() {
    // Horizons 1, 4, 2, 4 on p = 4: predicts at ticks 0, 1, 5, 7 → 11 ticks total.
    let strategy = Scripted {
        horizons: vec![1, 4, 2, 4],
        next: 0,
    };
    let mut runner = ChunkRunner::new(CountingPolicy::new(4), strategy);
    for tick in 0..11u32 {
        runner.step(&tick).unwrap();
    }
    let observed: Vec<u32> = runner.policy().seen.iter().map(|(o, _)| *o).collect();
    assert_eq!(observed, vec![0, 1, 5, 7]);
    let record = runner.record();
    assert_eq!(record.horizons(), vec![1, 4, 2, 4]);
    assert_eq!(
        record.horizon_histogram(),
        BTreeMap::from([(1, 1), (2, 1), (4, 2)])
    );
    // (1 + 4 + 2 + 4) / 4 = 2.75
    assert_eq!(record.mean_horizon(), Some(2.75));
    assert_eq!(
        record.executed_actions(),
        &[0.0, 100.0, 101.0, 102.0, 103.0, 200.0, 201.0, 300.0, 301.0, 302.0, 303.0]
    );
}

#[test]
fn strategy_requests_reach_the_policy() {
    let mut runner = ChunkRunner::new(
        CountingPolicy::new(3),
        "uncertainty:0.5:3".parse::<Strategy>().unwrap(),
    );
    runner.step(&0).unwrap();
    assert_eq!(
        runner.policy().seen[0].1,
        ChunkRequest {
            capture_step: None,
            samples: 3
        }
    );

    // AutoHorizon asks for step 2's attention; this policy ignores it, so the
    // strategy's error surfaces as RunnerError::Strategy.
    let mut runner = ChunkRunner::new(
        CountingPolicy::new(3),
        "autohorizon".parse::<Strategy>().unwrap(),
    );
    let err = runner.step(&0).unwrap_err();
    assert!(matches!(
        err,
        RunnerError::Strategy(HorizonError::MissingAttention)
    ));
    assert_eq!(
        runner.policy().seen[0].1,
        ChunkRequest {
            capture_step: Some(2),
            samples: 1
        }
    );
}

/// A policy that attaches attention: the TIED matrix of tests/alg_hand.rs (N = 3).
struct AttentivePolicy;

impl ChunkPolicy for AttentivePolicy {
    type Observation = ();
    type Error = CameraError;
    fn predict(&mut self, _: &(), request: &ChunkRequest) -> Result<PredictedChunk, CameraError> {
        assert_eq!(request.capture_step, Some(2));
        let tied = common::TIED.to_vec();
        Ok(
            PredictedChunk::new(vec![0.0, 1.0, 2.0, 3.0, 4.0], 5, 1).with_attention(
                Attention::Reduced {
                    weights: tied,
                    p: 5,
                },
            ),
        )
    }
}

#[test]
fn autohorizon_in_the_loop() {
    let mut runner = ChunkRunner::new(AttentivePolicy, "autohorizon".parse::<Strategy>().unwrap());
    let actions: Vec<f32> = (0..6).map(|_| runner.step(&()).unwrap()[0]).collect();
    assert_eq!(actions, vec![0.0, 1.0, 2.0, 0.0, 1.0, 2.0]);
    assert_eq!(runner.record().horizons(), vec![3, 3]);
    let estimate = runner
        .current_decision()
        .unwrap()
        .estimate
        .as_ref()
        .unwrap();
    assert_eq!((estimate.forward, estimate.backward), (3, 1));
}

/// d = 2 chunks with a fixed hand-made trajectory.
struct TrajectoryPolicy;

impl ChunkPolicy for TrajectoryPolicy {
    type Observation = ();
    type Error = CameraError;
    fn predict(&mut self, _: &(), _: &ChunkRequest) -> Result<PredictedChunk, CameraError> {
        // positions (0,0) (3,4) (3,4) (6,8) (6,8)
        Ok(PredictedChunk::new(
            vec![0.0, 0.0, 3.0, 4.0, 3.0, 4.0, 6.0, 8.0, 6.0, 8.0],
            5,
            2,
        ))
    }
}

#[test]
fn smoothness_of_a_hand_computed_sequence() {
    let mut runner = ChunkRunner::new(TrajectoryPolicy, StaticHorizon::new(4).unwrap());
    for _ in 0..4 {
        runner.step(&()).unwrap();
    }
    let record = runner.record();
    // executed: (0,0) (3,4) (3,4) (6,8); control_dt = 0.5 s
    // v0 = (3,4)/0.5 = (6,8), ‖v0‖ = 10; v1 = 0; v2 = (6,8) → 10.
    assert_eq!(
        record.joint_velocity_norms(0.5).unwrap(),
        vec![10.0, 0.0, 10.0]
    );
    // only joint 0: |3/0.5| = 6, 0, 6
    assert_eq!(
        record.joint_velocity_norms_of(0..1, 0.5).unwrap(),
        vec![6.0, 0.0, 6.0]
    );
    let s = record.smoothness(0.5).unwrap();
    // mean norm (10+0+10)/3; jumps |0−10| = 10, |10−0| = 10 → mean 10, max 10
    assert!((s.mean_velocity_norm - 20.0 / 3.0).abs() < 1e-12);
    assert_eq!((s.mean_norm_jump, s.max_norm_jump), (10.0, 10.0));
    assert!(matches!(
        record.smoothness(0.0),
        Err(HorizonError::InvalidControlDt { .. })
    ));
    assert!(matches!(
        record.smoothness(f64::NAN),
        Err(HorizonError::InvalidControlDt { .. })
    ));
    assert!(matches!(
        record.joint_velocity_norms_of(1..3, 0.5),
        Err(HorizonError::JointRangeOutOfBounds { .. })
    ));
}

#[test]
fn reset_drops_the_plan_and_the_record() {
    let mut runner = ChunkRunner::new(CountingPolicy::new(4), StaticHorizon::new(3).unwrap());
    runner.step(&0).unwrap();
    runner.step(&1).unwrap();
    runner.reset();
    assert_eq!(runner.record().ticks(), 0);
    assert!(runner.record().horizons().is_empty());
    assert_eq!(runner.record().mean_horizon(), None);
    assert_eq!(
        runner.record().joint_velocity_norms(0.1).unwrap(),
        Vec::<f64>::new()
    );
    // The next step re-plans at once, although 1 action of the old prefix was left.
    assert_eq!(runner.step(&2).unwrap(), vec![100.0]);
    assert_eq!(runner.policy().calls, 2);
    assert_eq!(runner.record().chunks()[0].start_tick, 0);
}

#[test]
fn policy_errors_propagate_and_the_next_step_retries() {
    let mut policy = CountingPolicy::new(2);
    policy.fail_on_call = Some(1);
    let mut runner = ChunkRunner::new(policy, StaticHorizon::new(2).unwrap());
    runner.step(&0).unwrap();
    runner.step(&1).unwrap();
    let err = runner.step(&2).unwrap_err();
    assert!(matches!(err, RunnerError::Policy(CameraError)));
    assert!(err.to_string().contains("camera unplugged"));
    runner.policy_mut().fail_on_call = None;
    assert_eq!(runner.step(&3).unwrap(), vec![100.0]);
    assert_eq!(runner.record().horizons(), vec![2, 2]);
}

/// Switches action dimension on its second chunk.
struct ShapeShifter(usize);

impl ChunkPolicy for ShapeShifter {
    type Observation = ();
    type Error = CameraError;
    fn predict(&mut self, _: &(), _: &ChunkRequest) -> Result<PredictedChunk, CameraError> {
        self.0 += 1;
        let d = self.0;
        Ok(PredictedChunk::new(vec![0.0; 2 * d], 2, d))
    }
}

#[test]
fn changing_action_dimension_is_an_error() {
    let mut runner = ChunkRunner::new(ShapeShifter(0), StaticHorizon::new(2).unwrap());
    runner.step(&()).unwrap();
    runner.step(&()).unwrap();
    assert!(matches!(
        runner.step(&()),
        Err(RunnerError::ActionDimChanged {
            expected: 1,
            got: 2
        })
    ));
}

/// A strategy that claims an impossible horizon.
struct Liar;

impl HorizonStrategy for Liar {
    fn request(&self) -> ChunkRequest {
        ChunkRequest::PLAIN
    }
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        Ok(Decision {
            horizon: 0,
            action_dim: chunk.action_dim,
            actions: vec![],
            estimate: None,
        })
    }
}

#[test]
fn out_of_range_decisions_are_caught() {
    let mut runner = ChunkRunner::new(CountingPolicy::new(3), Liar);
    assert!(matches!(
        runner.step(&0),
        Err(RunnerError::HorizonOutOfRange {
            horizon: 0,
            prediction_horizon: 3
        })
    ));
}
