//! What the asynchronous runner is told: when to ask for the next chunk
//! ([`Trigger`]), how an arriving chunk meets the queue ([`Overlap`]), and how
//! the inference delay is estimated.

use std::fmt;
use std::str::FromStr;

/// When the runner asks the policy thread for the next chunk. Either way at
/// most one request is in flight, and a request is always made when no chunk
/// has arrived yet or the queue has run dry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trigger {
    /// lerobot's `chunk_size_threshold`: request when, after this tick's action
    /// was taken from the queue, `queue_len / chunk_size ≤ threshold`, where
    /// `chunk_size` is the largest `p` received so far (lerobot's
    /// `action_chunk_size`). Must lie in `[0, 1]`, as lerobot requires.
    Threshold(f64),
    /// Request in the tick that executes index `request_index` of the current
    /// chunk, so that with the estimated delay the next chunk arrives exactly
    /// when the executed prefix reaches the delay-aware switch index (see
    /// [`crate::realtime::delay_aware_switch`]).
    Horizon,
}

/// How an arriving chunk is merged with the queue of the current one. Actions
/// are matched by timestep (README, "Real-time execution"); the new chunk's
/// stale actions (timestep already executed) are dropped first in every mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overlap {
    /// Real-Time Chunking: the new chunk replaces the queue, because the policy
    /// was handed the old plan ([`crate::realtime::Remainder`]) and already made
    /// its chunk continue it. The only mode in which the policy gets a guide.
    Rtc,
    /// lerobot `weighted_average`: `0.3·old + 0.7·new`.
    WeightedAverage,
    /// lerobot `latest_only`: `new` (the same queue as `Rtc`, without a guide).
    LatestOnly,
    /// lerobot `average`: `0.5·old + 0.5·new`.
    Average,
    /// lerobot `conservative`: `0.7·old + 0.3·new`.
    Conservative,
}

impl Overlap {
    /// Every mode, in the order of lerobot's `AGGREGATE_FUNCTIONS` after `Rtc`.
    pub const ALL: [Overlap; 5] = [
        Overlap::Rtc,
        Overlap::WeightedAverage,
        Overlap::LatestOnly,
        Overlap::Average,
        Overlap::Conservative,
    ];

    /// `(w_old, w_new)` of the blend `w_old·old + w_new·new` for a timestep in
    /// both the queue and the new chunk; `Rtc` keeps the new action.
    pub const fn weights(self) -> (f32, f32) {
        match self {
            Overlap::Rtc | Overlap::LatestOnly => (0.0, 1.0),
            Overlap::WeightedAverage => (0.3, 0.7),
            Overlap::Average => (0.5, 0.5),
            Overlap::Conservative => (0.7, 0.3),
        }
    }

    /// One coordinate of the merged action. Computed in f32 as
    /// `w_old·old + w_new·new`, the order lerobot's lambdas evaluate in on f32
    /// tensors; the two replacing modes return `new` untouched (no `0·old`,
    /// which would turn an infinite old value into NaN).
    pub fn combine(self, old: f32, new: f32) -> f32 {
        match self {
            Overlap::Rtc | Overlap::LatestOnly => new,
            _ => {
                let (w_old, w_new) = self.weights();
                w_old * old + w_new * new
            }
        }
    }

    /// Whether the policy is handed the remainder of the current plan.
    pub const fn guides(self) -> bool {
        matches!(self, Overlap::Rtc)
    }

    /// The name lerobot's `aggregate_fn_name` uses (`rtc` for RTC).
    pub const fn name(self) -> &'static str {
        match self {
            Overlap::Rtc => "rtc",
            Overlap::WeightedAverage => "weighted_average",
            Overlap::LatestOnly => "latest_only",
            Overlap::Average => "average",
            Overlap::Conservative => "conservative",
        }
    }
}

impl fmt::Display for Overlap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An overlap name that is none of [`Overlap::ALL`]'s.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown overlap mode {0:?}; expected one of rtc, weighted_average, latest_only, average, conservative")]
pub struct ParseOverlapError(pub String);

impl FromStr for Overlap {
    type Err = ParseOverlapError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Overlap::ALL
            .into_iter()
            .find(|o| o.name() == s)
            .ok_or_else(|| ParseOverlapError(s.to_owned()))
    }
}

/// Configuration of an [`crate::realtime::AsyncRunner`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RealtimeConfig {
    pub trigger: Trigger,
    pub overlap: Overlap,
    /// The delay estimate is the maximum of the last `delay_window` measured
    /// delays (≥ 1). A maximum because a switch planned too early costs late
    /// ticks while one planned too late only costs a few actions of horizon;
    /// a window so a one-off stall (first-call kernel compilation) ages out.
    pub delay_window: usize,
    /// Under [`Trigger::Horizon`], keep the planned switch at most at
    /// `p − slack`, so an inference up to `slack` ticks slower than estimated
    /// still arrives before the chunk runs out. Never overrides reachability.
    pub slack: usize,
}

impl RealtimeConfig {
    /// Default `delay_window`.
    pub const DEFAULT_DELAY_WINDOW: usize = 10;

    /// lerobot's async-client defaults: `chunk_size_threshold = 0.5`,
    /// `aggregate_fn_name = weighted_average`.
    pub const fn lerobot() -> Self {
        Self {
            trigger: Trigger::Threshold(0.5),
            overlap: Overlap::WeightedAverage,
            delay_window: Self::DEFAULT_DELAY_WINDOW,
            slack: 0,
        }
    }

    /// Delay-aware AutoHorizon: the horizon trigger with RTC overlap.
    pub const fn autohorizon() -> Self {
        Self {
            trigger: Trigger::Horizon,
            overlap: Overlap::Rtc,
            delay_window: Self::DEFAULT_DELAY_WINDOW,
            slack: 0,
        }
    }

    pub const fn with_trigger(mut self, trigger: Trigger) -> Self {
        self.trigger = trigger;
        self
    }

    pub const fn with_overlap(mut self, overlap: Overlap) -> Self {
        self.overlap = overlap;
        self
    }

    pub const fn with_delay_window(mut self, delay_window: usize) -> Self {
        self.delay_window = delay_window;
        self
    }

    pub const fn with_slack(mut self, slack: usize) -> Self {
        self.slack = slack;
        self
    }

    /// Reject a threshold outside `[0, 1]` (or NaN) and a zero delay window.
    pub fn validate(&self) -> Result<(), StartError> {
        if let Trigger::Threshold(threshold) = self.trigger {
            // Written so that NaN fails too.
            if !(0.0..=1.0).contains(&threshold) {
                return Err(StartError::ThresholdOutOfRange { threshold });
            }
        }
        if self.delay_window == 0 {
            return Err(StartError::ZeroDelayWindow);
        }
        Ok(())
    }
}

/// Why an [`crate::realtime::AsyncRunner`] could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("chunk_size_threshold {threshold} is outside [0, 1] (lerobot's range: 0 requests only when the queue is empty, 1 on every tick)")]
    ThresholdOutOfRange { threshold: f64 },
    #[error("delay_window must be at least 1: the delay estimate is the maximum of the last delay_window measured delays")]
    ZeroDelayWindow,
    #[error("could not spawn the policy thread: {0}")]
    Spawn(#[source] std::io::Error),
}
