//! The delay-aware rule on its own: hand-worked cases and a seeded property
//! loop.

use autohorizon::rng::SplitMix64;
use autohorizon::{delay_aware_switch, SwitchPlan};

#[test]
fn delay_aware_switch_hand_cases() {
    // (e, p, f, d, slack) → (e', r, reachable), each worked from
    // L = f + max(d, 1), e' = min(max(min(e, p − slack), L), p), r = max(e' − d, f).
    let cases = [
        ((6, 10, 0, 3, 0), (6, 3, true)),   // e already reachable: kept
        ((2, 10, 0, 3, 0), (3, 0, true)),   // raised to L = 3, request at once
        ((2, 10, 3, 3, 0), (6, 3, true)),   // own stale prefix counts: L = 6
        ((10, 10, 2, 3, 0), (10, 7, true)), // full chunk
        ((10, 10, 2, 3, 4), (6, 3, true)),  // slack caps at 6
        ((10, 10, 2, 3, 8), (5, 2, true)),  // cap 2 < L = 5: reachability wins
        ((4, 6, 3, 5, 0), (6, 3, false)),   // L = 8 > p: switch at p, request now
        ((3, 10, 0, 0, 0), (3, 2, true)),   // d = 0 counts as 1
        ((0, 10, 0, 2, 0), (2, 0, true)),   // a zero horizon is raised
        ((5, 0, 0, 1, 0), (0, 0, false)),   // empty chunk: no panic
    ];
    for ((e, p, f, d, slack), (switch_index, request_index, reachable)) in cases {
        assert_eq!(
            delay_aware_switch(e, p, f, d, slack),
            SwitchPlan {
                switch_index,
                request_index,
                reachable
            },
            "e={e} p={p} f={f} d={d} slack={slack}"
        );
    }
    let m = usize::MAX;
    let plan = delay_aware_switch(m, m, m, m, 0); // saturates, no overflow
    assert_eq!(plan.switch_index, m);
}

#[test]
fn delay_aware_switch_never_plans_before_the_delay_allows() {
    let mut rng = SplitMix64::new(7);
    for _ in 0..20_000 {
        let p = 1 + rng.below(50) as usize;
        let draw = |rng: &mut SplitMix64, n: usize| rng.below(n as u64 + 1) as usize;
        let (e, f, d, slack) = (
            draw(&mut rng, p + 2),
            draw(&mut rng, p + 2),
            draw(&mut rng, p + 2),
            draw(&mut rng, p),
        );
        let plan = delay_aware_switch(e, p, f, d, slack);
        let d1 = d.max(1);
        let ctx = format!("e={e} p={p} f={f} d={d} slack={slack}: {plan:?}");
        assert!(plan.switch_index <= p, "{ctx}");
        assert!(plan.switch_index >= (f + d1).min(p), "{ctx}");
        assert!(plan.request_index >= f, "{ctx}");
        assert_eq!(plan.reachable, f + d1 <= p, "{ctx}");
        if plan.reachable {
            // Requested d ticks before the switch, so it can arrive in time.
            assert_eq!(plan.request_index + d1, plan.switch_index, "{ctx}");
        }
        if f + d1 <= e && e <= p.saturating_sub(slack) {
            assert_eq!(plan.switch_index, e, "a reachable horizon is kept: {ctx}");
        }
    }
}
