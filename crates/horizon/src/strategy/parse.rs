//! [`Strategy`]: any one strategy, chosen at run time, with its string form
//! (`FromStr` / `Display`).

use std::fmt;
use std::str::FromStr;

use crate::alg::AutoHorizonConfig;
use crate::error::HorizonError;
use crate::strategy::autohorizon::AutoHorizon;
use crate::strategy::baselines::{ActionTrigger, RandomHorizon, StaticHorizon, UncertaintyProxy};
use crate::strategy::interface::{ChunkRequest, Decision, HorizonStrategy, PredictedChunk};

/// Any of the strategies of this module, chosen at run time (e.g. from a CLI flag).
///
/// Parses from `autohorizon`, `static:E`, `random`, `random:SEED`,
/// `action-trigger:T`, `uncertainty:T` and `uncertainty:T:K`; displays back to
/// the same form.
#[derive(Debug, Clone, PartialEq)]
pub enum Strategy {
    AutoHorizon(AutoHorizon),
    Static(StaticHorizon),
    Random(RandomHorizon),
    ActionTrigger(ActionTrigger),
    UncertaintyProxy(UncertaintyProxy),
}

impl HorizonStrategy for Strategy {
    fn request(&self) -> ChunkRequest {
        match self {
            Strategy::AutoHorizon(s) => s.request(),
            Strategy::Static(s) => s.request(),
            Strategy::Random(s) => s.request(),
            Strategy::ActionTrigger(s) => s.request(),
            Strategy::UncertaintyProxy(s) => s.request(),
        }
    }

    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        match self {
            Strategy::AutoHorizon(s) => s.decide(chunk),
            Strategy::Static(s) => s.decide(chunk),
            Strategy::Random(s) => s.decide(chunk),
            Strategy::ActionTrigger(s) => s.decide(chunk),
            Strategy::UncertaintyProxy(s) => s.decide(chunk),
        }
    }
}

impl fmt::Display for Strategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Strategy::AutoHorizon(a) => {
                let c = a.config();
                if *c == AutoHorizonConfig::default() {
                    write!(f, "autohorizon")
                } else {
                    write!(
                        f,
                        "autohorizon:{}:{}:{}",
                        c.quantile, c.threshold, c.capture_step
                    )
                }
            }
            Strategy::Static(s) => write!(f, "static:{}", s.horizon()),
            Strategy::Random(s) => write!(f, "random:{}", s.seed()),
            Strategy::ActionTrigger(s) => write!(f, "action-trigger:{}", s.threshold()),
            Strategy::UncertaintyProxy(s) => {
                write!(f, "uncertainty:{}:{}", s.threshold(), s.samples())
            }
        }
    }
}

/// A strategy string that did not parse; the message names the bad part.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid horizon strategy `{input}`: {reason}")]
pub struct ParseStrategyError {
    pub input: String,
    pub reason: String,
}

const STRATEGY_FORMS: &str =
    "expected autohorizon[:Q:TAU[:STEP]], static:E, random[:SEED], action-trigger:T or uncertainty:T[:K]";

impl FromStr for Strategy {
    type Err = ParseStrategyError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let fail = |reason: String| ParseStrategyError {
            input: input.to_string(),
            reason,
        };
        let parts: Vec<&str> = input.trim().split(':').collect();
        let arity = |allowed: &[usize]| -> Result<(), ParseStrategyError> {
            if allowed.contains(&parts.len()) {
                Ok(())
            } else {
                Err(fail(format!(
                    "`{}` takes {} argument(s) but got {}",
                    parts[0],
                    allowed
                        .iter()
                        .map(|n| (n - 1).to_string())
                        .collect::<Vec<_>>()
                        .join(" or "),
                    parts.len() - 1
                )))
            }
        };
        let threshold = |what: &str, text: &str| -> Result<f64, ParseStrategyError> {
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
                _ => Err(fail(format!(
                    "{what} `{text}` is not a finite non-negative number"
                ))),
            }
        };

        match parts[0] {
            "autohorizon" => {
                arity(&[1, 3, 4])?;
                let mut config = AutoHorizonConfig::default();
                if parts.len() > 1 {
                    config.quantile = threshold("AutoHorizon quantile q", parts[1])?;
                    config.threshold = threshold("AutoHorizon plateau threshold tau", parts[2])?;
                }
                if let Some(text) = parts.get(3) {
                    config.capture_step = text.parse::<usize>().map_err(|_| {
                        fail(format!(
                            "AutoHorizon capture step `{text}` is not a non-negative integer"
                        ))
                    })?;
                }
                AutoHorizon::new(config)
                    .map(Strategy::AutoHorizon)
                    .map_err(|e| fail(e.to_string()))
            }
            "static" => {
                arity(&[2])?;
                match parts[1].parse::<usize>() {
                    Ok(e) if e >= 1 => Ok(Strategy::Static(StaticHorizon { horizon: e })),
                    _ => Err(fail(format!(
                        "static horizon `{}` is not a positive integer",
                        parts[1]
                    ))),
                }
            }
            "random" => {
                arity(&[1, 2])?;
                let seed = match parts.get(1) {
                    None => RandomHorizon::DEFAULT_SEED,
                    Some(text) => text.parse::<u64>().map_err(|_| {
                        fail(format!(
                            "random seed `{text}` is not a non-negative integer"
                        ))
                    })?,
                };
                Ok(Strategy::Random(RandomHorizon::new(seed)))
            }
            "action-trigger" => {
                arity(&[2])?;
                let t = threshold("action-trigger threshold", parts[1])?;
                Ok(Strategy::ActionTrigger(ActionTrigger { threshold: t }))
            }
            "uncertainty" => {
                arity(&[2, 3])?;
                let t = threshold("uncertainty threshold", parts[1])?;
                let k = match parts.get(2) {
                    None => UncertaintyProxy::DEFAULT_SAMPLES,
                    Some(text) => match text.parse::<usize>() {
                        Ok(k) if k >= 2 => k,
                        _ => {
                            return Err(fail(format!(
                                "uncertainty sample count `{text}` is not an integer >= 2"
                            )))
                        }
                    },
                };
                Ok(Strategy::UncertaintyProxy(UncertaintyProxy {
                    threshold: t,
                    samples: k,
                }))
            }
            other => Err(fail(format!(
                "unknown strategy `{other}`; {STRATEGY_FORMS}"
            ))),
        }
    }
}
