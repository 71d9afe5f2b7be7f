//! Delay-aware AutoHorizon: when to switch to the next chunk and when to ask
//! for it, given the horizon a strategy read from the chunk and the measured
//! inference delay. The rule and its reasons are in the README ("Delay-aware
//! AutoHorizon"); this module is the arithmetic.

use std::collections::VecDeque;

/// Running estimate of the inference delay in ticks: the maximum of the last
/// `window` measured delays. A maximum because planning the switch too early
/// costs held ("late") ticks on the robot, planning it too late only a few
/// actions of horizon; a window so that a one-off stall ages out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DelayEstimator {
    window: usize,
    recent: VecDeque<usize>,
}

impl DelayEstimator {
    /// `window` is clamped to at least 1 (the runner's config rejects 0
    /// before it gets here).
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        Self {
            window,
            recent: VecDeque::with_capacity(window),
        }
    }

    /// Add one measured delay, forgetting the oldest beyond the window.
    pub fn record(&mut self, delay: usize) {
        if self.recent.len() == self.window {
            self.recent.pop_front();
        }
        self.recent.push_back(delay);
    }

    /// The estimate, `None` before the first measurement.
    pub fn estimate(&self) -> Option<usize> {
        self.recent.iter().copied().max()
    }

    /// The delays the estimate is taken over, oldest first.
    pub fn recent(&self) -> impl Iterator<Item = usize> + '_ {
        self.recent.iter().copied()
    }

    pub fn window(&self) -> usize {
        self.window
    }
}

/// Where a chunk should hand over to the next one, in the chunk's own indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SwitchPlan {
    /// `e'`: the next chunk should take over from this index on, i.e. the
    /// chunk executes (or has skipped as stale) indices `0 … e'−1`.
    pub switch_index: usize,
    /// `r = e' − d`: request the next chunk in the tick that executes this
    /// index (at least `first_index`: a request cannot precede the arrival).
    pub request_index: usize,
    /// `false` when even a request in the arrival tick cannot bring the next
    /// chunk before this one runs out (`first_index + d > p`): then the switch
    /// is `p` and at least `first_index + d − p` held ticks are to be expected.
    pub reachable: bool,
}

/// The delay-aware rule:
///
/// * `d = max(delay, 1)` — a reply is never usable in the tick that asked.
/// * earliest reachable switch `L = first_index + d`: the earliest request is
///   in the arrival tick, which executes index `first_index`.
/// * `e' = min(max(min(horizon, p − slack), L), p)`: the strategy's horizon,
///   capped by the slack, raised to what the delay can reach, never past `p`.
/// * `r = max(e' − d, first_index)`.
///
/// `horizon` is what the strategy read (AutoHorizon's `N`), `first_index` the
/// chunk's first executed index (its stale count), `delay` the current
/// estimate. Saturating arithmetic throughout: no input panics.
pub fn delay_aware_switch(
    horizon: usize,
    prediction_horizon: usize,
    first_index: usize,
    delay: usize,
    slack: usize,
) -> SwitchPlan {
    let p = prediction_horizon;
    let d = delay.max(1);
    let earliest = first_index.saturating_add(d);
    let capped = horizon.min(p.saturating_sub(slack));
    let switch_index = capped.max(earliest).min(p);
    SwitchPlan {
        switch_index,
        request_index: switch_index.saturating_sub(d).max(first_index),
        reachable: earliest <= p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimator_is_the_max_of_the_window() {
        let mut e = DelayEstimator::new(2);
        assert_eq!(e.estimate(), None);
        e.record(5);
        e.record(1);
        assert_eq!(e.estimate(), Some(5));
        e.record(2); // 5 falls out of the window
        assert_eq!(e.estimate(), Some(2));
        assert_eq!(e.recent().collect::<Vec<_>>(), vec![1, 2]);
    }
}
