//! The baselines and the AutoHorizon strategy on hand-made chunks.

mod common;

use std::collections::BTreeSet;

use autohorizon::{
    ActionTrigger, Attention, AutoHorizon, AutoHorizonConfig, ChunkRequest, HorizonError,
    HorizonStrategy, PredictedChunk, RandomHorizon, StaticHorizon, Strategy, UncertaintyProxy,
};

/// p = 5, d = 1 chunk whose action i is `10 + i`.
fn ramp(p: usize) -> PredictedChunk {
    PredictedChunk::new((0..p).map(|i| 10.0 + i as f32).collect(), p, 1)
}

#[test]
fn static_executes_e_actions_clamped_to_p() {
    let chunk = ramp(5);
    let mut s = StaticHorizon::new(3).unwrap();
    assert_eq!(s.request(), ChunkRequest::PLAIN);
    let d = s.decide(&chunk).unwrap();
    assert_eq!(d.horizon, 3);
    assert_eq!(d.actions, vec![10.0, 11.0, 12.0]);
    assert_eq!(d.estimate, None);
    let d = StaticHorizon::new(8).unwrap().decide(&chunk).unwrap();
    assert_eq!((d.horizon, d.actions.len()), (5, 5));
    assert!(StaticHorizon::new(0).is_err());
}

#[test]
fn random_is_seeded_reproducible_and_covers_one_to_p() {
    let chunk = ramp(6);
    let draw = |seed: u64, n: usize| -> Vec<usize> {
        let mut s = RandomHorizon::new(seed);
        (0..n).map(|_| s.decide(&chunk).unwrap().horizon).collect()
    };
    let a = draw(42, 600);
    assert_eq!(a, draw(42, 600), "same seed, same horizons");
    assert_ne!(a, draw(43, 600), "another seed, another stream");
    assert!(a.iter().all(|&h| (1..=6).contains(&h)));
    let seen: BTreeSet<usize> = a.iter().copied().collect();
    assert_eq!(seen, (1..=6).collect(), "U{{1..p}} reaches both ends");
    // Executed actions are the chunk's prefix.
    let mut s = RandomHorizon::new(7);
    let d = s.decide(&chunk).unwrap();
    assert_eq!(d.actions, chunk.actions[..d.horizon].to_vec());
    // p = 1: the only possible horizon.
    assert_eq!(RandomHorizon::new(0).decide(&ramp(1)).unwrap().horizon, 1);
}

#[test]
fn action_trigger_stops_before_the_first_jump() {
    // d = 2, p = 5; consecutive distances:
    //   a0 (0,0) → a1 (0.25,0): 0.25
    //   a1 → a2 (0.5,0): 0.25
    //   a2 → a3 (0.875,0.5): √(0.375² + 0.5²) = √0.390625 = 0.625
    //   a3 → a4 (0.875,0.5): 0
    let chunk = PredictedChunk::new(
        vec![0.0, 0.0, 0.25, 0.0, 0.5, 0.0, 0.875, 0.5, 0.875, 0.5],
        5,
        2,
    );
    let horizon = |t: f64| {
        ActionTrigger::new(t)
            .unwrap()
            .decide(&chunk)
            .unwrap()
            .horizon
    };
    // τ_a = 0.3: first i with distance > 0.3 is i = 2 → horizon 3.
    assert_eq!(horizon(0.3), 3);
    // τ_a = 0.25: 0.25 is not > 0.25 (strict), so again i = 2 → 3.
    assert_eq!(horizon(0.25), 3);
    // τ_a = 0.2: i = 0 already jumps → horizon 1.
    assert_eq!(horizon(0.2), 1);
    // τ_a = 0.625: no distance exceeds it → p = 5.
    assert_eq!(horizon(0.625), 5);
    let d = ActionTrigger::new(0.3).unwrap().decide(&chunk).unwrap();
    assert_eq!(d.actions, vec![0.0, 0.0, 0.25, 0.0, 0.5, 0.0]);
    assert!(ActionTrigger::new(-1.0).is_err());
}

#[test]
fn uncertainty_proxy_two_samples() {
    // k = 2, p = 4, d = 2. Population variance of two values x, y is ((x−y)/2)².
    //   step 0: A (0,0)  B (0,0)   → var (0, 0)          → mean over dims 0
    //   step 1: A (1,1)  B (1,1.5) → var (0, 0.0625)     → 0.03125
    //   step 2: A (2,2)  B (3,2)   → var (0.25, 0)       → 0.125
    //   step 3: A (3,3)  B (3,3)   → 0
    // Mean chunk: (0,0), (1,1.25), (2.5,2), (3,3).
    let a = vec![0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0];
    let b = vec![0.0, 0.0, 1.0, 1.5, 3.0, 2.0, 3.0, 3.0];
    let chunk = PredictedChunk::new(a.clone(), 4, 2).with_samples(vec![a, b]);
    let decide = |t: f64| UncertaintyProxy::new(t, 2).unwrap().decide(&chunk).unwrap();
    // τ_u = 0.1: first step above is 2 → horizon 2, mean of steps 0..2 executed.
    let d = decide(0.1);
    assert_eq!(d.horizon, 2);
    assert_eq!(d.actions, vec![0.0, 0.0, 1.0, 1.25]);
    // τ_u = 0.01: step 1 (0.03125) is the first above → horizon 1.
    assert_eq!(decide(0.01).horizon, 1);
    // τ_u = 0.125: nothing is strictly above → p = 4, the whole mean chunk.
    let d = decide(0.125);
    assert_eq!(d.horizon, 4);
    assert_eq!(d.actions, vec![0.0, 0.0, 1.0, 1.25, 2.5, 2.0, 3.0, 3.0]);
}

#[test]
fn uncertainty_proxy_three_and_four_samples() {
    // k = 4, d = 1, p = 3:
    //   step 0: (1,1,1,1) mean 1 var 0
    //   step 1: (0,0,0,4) mean 1 var (1+1+1+9)/4 = 3
    //   step 2: (0,0,0,0) mean 0 var 0
    let s = |v: [f32; 3]| v.to_vec();
    let samples = vec![
        s([1.0, 0.0, 0.0]),
        s([1.0, 0.0, 0.0]),
        s([1.0, 0.0, 0.0]),
        s([1.0, 4.0, 0.0]),
    ];
    let chunk = PredictedChunk::new(samples[0].clone(), 3, 1).with_samples(samples);
    let mut proxy = UncertaintyProxy::new(1.0, 4).unwrap();
    assert_eq!(
        proxy.request(),
        ChunkRequest {
            capture_step: None,
            samples: 4
        }
    );
    let d = proxy.decide(&chunk).unwrap();
    assert_eq!((d.horizon, d.actions.clone()), (1, vec![1.0]));
    // τ_u = 3: 3 is not > 3 → p; executed = mean chunk [1, 1, 0].
    let d = UncertaintyProxy::new(3.0, 4)
        .unwrap()
        .decide(&chunk)
        .unwrap();
    assert_eq!((d.horizon, d.actions), (3, vec![1.0, 1.0, 0.0]));

    // k = 3, d = 1, p = 2: step 0 (0,1,2) mean 1 var (1+0+1)/3 = 2/3 > 0.5 at
    // step 0 → horizon would be 0, raised to the minimum of 1; action = mean 1.
    let samples = vec![vec![0.0, 5.0], vec![1.0, 5.0], vec![2.0, 5.0]];
    let chunk = PredictedChunk::new(samples[0].clone(), 2, 1).with_samples(samples);
    let d = UncertaintyProxy::new(0.5, 3)
        .unwrap()
        .decide(&chunk)
        .unwrap();
    assert_eq!((d.horizon, d.actions), (1, vec![1.0]));
}

#[test]
fn uncertainty_proxy_reports_missing_or_malformed_samples() {
    let chunk = ramp(3);
    let mut proxy = UncertaintyProxy::new(0.1, 4).unwrap();
    let err = proxy.decide(&chunk).unwrap_err();
    assert_eq!(
        err,
        HorizonError::MissingSamples {
            requested: 4,
            got: 0
        }
    );
    assert!(err.to_string().contains("ChunkRequest::samples"));
    let bad = ramp(3).with_samples(vec![vec![0.0; 3], vec![0.0; 2]]);
    assert!(matches!(
        proxy.decide(&bad),
        Err(HorizonError::SampleShapeMismatch {
            index: 1,
            expected: 3,
            actual: 2
        })
    ));
    assert!(UncertaintyProxy::new(0.1, 1).is_err());
}

#[test]
fn autohorizon_strategy_uses_the_captured_attention() {
    // The TIED matrix of tests/alg_hand.rs: N = 3 (worked out there).
    let tied = common::TIED.to_vec();
    let mut s = AutoHorizon::default();
    assert_eq!(
        s.request(),
        ChunkRequest {
            capture_step: Some(2),
            samples: 1
        }
    );
    let chunk = ramp(5).with_attention(Attention::Reduced {
        weights: tied.clone(),
        p: 5,
    });
    let d = s.decide(&chunk).unwrap();
    assert_eq!(d.horizon, 3);
    assert_eq!(d.actions, vec![10.0, 11.0, 12.0]);
    assert_eq!(
        d.estimate.as_ref().map(|e| (e.forward, e.backward)),
        Some((3, 1))
    );

    assert_eq!(s.decide(&ramp(5)), Err(HorizonError::MissingAttention));
    let wrong_p = ramp(4).with_attention(Attention::Reduced {
        weights: tied,
        p: 5,
    });
    assert_eq!(
        s.decide(&wrong_p),
        Err(HorizonError::AttentionChunkMismatch {
            attention_p: 5,
            chunk_p: 4
        })
    );
}

#[test]
fn malformed_chunks_are_errors_for_every_strategy() {
    let bad = PredictedChunk::new(vec![0.0; 5], 3, 2);
    let empty = PredictedChunk::new(vec![], 0, 2);
    for text in [
        "autohorizon",
        "static:2",
        "random",
        "action-trigger:0.1",
        "uncertainty:0.1",
    ] {
        let mut s: Strategy = text.parse().unwrap();
        assert!(
            matches!(s.decide(&bad), Err(HorizonError::ChunkShapeMismatch { .. })),
            "{text}"
        );
        assert!(
            matches!(s.decide(&empty), Err(HorizonError::EmptyChunk { .. })),
            "{text}"
        );
    }
}

#[test]
fn strategies_parse_from_cli_strings() {
    let parse = |s: &str| s.parse::<Strategy>().unwrap();
    assert_eq!(
        parse("autohorizon"),
        Strategy::AutoHorizon(AutoHorizon::default())
    );
    assert_eq!(
        parse("static:7"),
        Strategy::Static(StaticHorizon::new(7).unwrap())
    );
    assert_eq!(parse("random"), Strategy::Random(RandomHorizon::new(0)));
    assert_eq!(parse("random:99"), Strategy::Random(RandomHorizon::new(99)));
    assert_eq!(
        parse("action-trigger:0.05"),
        Strategy::ActionTrigger(ActionTrigger::new(0.05).unwrap())
    );
    assert_eq!(
        parse("uncertainty:0.1"),
        Strategy::UncertaintyProxy(UncertaintyProxy::new(0.1, 4).unwrap())
    );
    assert_eq!(
        parse("uncertainty:0.3:8"),
        Strategy::UncertaintyProxy(UncertaintyProxy::new(0.3, 8).unwrap())
    );
    let tuned = AutoHorizonConfig {
        quantile: 0.8,
        threshold: 0.25,
        capture_step: 4,
    };
    assert_eq!(
        parse("autohorizon:0.8:0.25:4"),
        Strategy::AutoHorizon(AutoHorizon::new(tuned).unwrap())
    );
    // Display gives back a string that parses to the same strategy.
    for s in [
        "autohorizon",
        "autohorizon:0.8:0.25:4",
        "static:7",
        "random:99",
        "action-trigger:0.05",
        "uncertainty:0.3:8",
    ] {
        assert_eq!(parse(s).to_string(), s);
        assert_eq!(parse(&parse(s).to_string()), parse(s));
    }
    // The parsed strategy's request is the underlying one's.
    assert_eq!(parse("uncertainty:0.1:3").request().samples, 3);
}

#[test]
fn bad_strategy_strings_name_the_bad_part_on_one_line() {
    let cases = [
        ("static:x", "`x`"),
        ("static:0", "`0`"),
        ("static", "takes 1 argument"),
        ("random:abc", "`abc`"),
        ("action-trigger:-1", "`-1`"),
        ("action-trigger:nan", "`nan`"),
        ("uncertainty:0.1:1", "`1`"),
        ("uncertainty:zz", "`zz`"),
        ("uncertainty:0.1:4:5", "takes 1 or 2 argument"),
        ("autohorizon:3", "takes 0 or 2 or 3 argument"),
        ("autohorizon:1.5:0.3", "1.5"),
        ("autohorizon:0.9:x", "`x`"),
        ("autohorizon:0.9:0.3:two", "`two`"),
        ("banana", "unknown strategy `banana`"),
    ];
    for (input, needle) in cases {
        let err = input.parse::<Strategy>().unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains(needle), "{input}: {msg}");
        assert!(
            msg.contains(input),
            "{input}: message should quote the input: {msg}"
        );
        assert!(!msg.contains('\n'), "{input}: one line please: {msg}");
    }
}
