//! Horizon strategies: AutoHorizon and the baselines of the paper, behind one
//! trait so a controller can swap them from a command-line string.
//!
//! The shared types and the trait live in `interface`, which every other
//! submodule uses; this module only gathers the public names.

mod autohorizon;
mod baselines;
mod interface;
mod parse;

pub use autohorizon::AutoHorizon;
pub use baselines::{ActionTrigger, RandomHorizon, StaticHorizon, UncertaintyProxy};
pub use interface::{ChunkRequest, Decision, HorizonStrategy, PredictedChunk};
pub use parse::{ParseStrategyError, Strategy};
