//! Asynchronous execution: [`AsyncRunner`] hands out one action per control
//! tick from a queue while the policy predicts the next chunk on its own
//! thread, and delay-aware AutoHorizon ([`delay_aware_switch`]) plans each
//! switch so that the measured inference delay can reach it.
//!
//! No async runtime and no tensor library: a `std::thread`, two `mpsc`
//! channels and plain `Vec<f32>` rows. Every rule (the order of a step, the
//! timestep alignment borrowed from lerobot 0.6.1's async client, the two
//! triggers, the five overlap modes, late chunks, the velocity jump, and the
//! delay-aware switch) is written down in the crate README under "Real-time
//! execution", next to the conventions of Alg. 1.
//!
//! * `config` — [`RealtimeConfig`], [`Trigger`], [`Overlap`].
//! * `schedule` — [`DelayEstimator`], [`delay_aware_switch`].
//! * `queue` — the timestep-keyed action queue and lerobot's merge.
//! * `worker` — [`RealtimePolicy`], [`Remainder`], the policy thread.
//! * `record` — [`RealtimeRecord`], [`RealtimeChunkRecord`].
//! * `runner` — [`AsyncRunner`].

mod config;
mod queue;
mod record;
mod runner;
mod schedule;
mod worker;

pub use config::{Overlap, ParseOverlapError, RealtimeConfig, StartError, Trigger};
pub use record::{RealtimeChunkRecord, RealtimeRecord};
pub use runner::{ActionSource, AsyncRunner, RealtimeError, TickOutput};
pub use schedule::{delay_aware_switch, DelayEstimator, SwitchPlan};
pub use worker::{IgnoreGuide, RealtimePolicy, Remainder};
