//! The policy side of the asynchronous runner: the trait a real-time policy
//! implements, the guide it gets for RTC, and the thread that runs it (and the
//! horizon strategy, so that reading the attention never costs a control tick).

use std::sync::mpsc::{Receiver, Sender};

use crate::error::HorizonError;
use crate::runner::ChunkPolicy;
use crate::strategy::{ChunkRequest, HorizonStrategy, PredictedChunk};

/// The current plan from the request tick on, handed to the policy under
/// [`crate::realtime::Overlap::Rtc`] so that it can make the new chunk
/// continue it (Real-Time Chunking: freeze the first `delay` actions to these
/// rows, guide the rest).
#[derive(Debug, Clone, PartialEq)]
pub struct Remainder {
    /// `rows × action_dim`, row-major, robot units (as in [`PredictedChunk`]).
    /// Row `i` is what the runner will execute at the new chunk's index `i`
    /// unless the new chunk arrives first: row 0 is the action executed in the
    /// request tick itself, rows 1… the queue behind it. Fewer rows than `p`
    /// when the plan ends earlier (RTC pads).
    pub actions: Vec<f32>,
    pub rows: usize,
    pub action_dim: usize,
    /// The delay estimate in ticks (≥ 1): how many of the new chunk's first
    /// actions are expected to be stale when it arrives — RTC's
    /// `inference_delay`. The runner drops the *measured* number on arrival.
    pub delay: usize,
}

impl Remainder {
    /// Row `i`, `None` past the end.
    pub fn action(&self, i: usize) -> Option<&[f32]> {
        let start = i.checked_mul(self.action_dim)?;
        self.actions.get(start..start.checked_add(self.action_dim)?)
    }
}

/// A policy the [`crate::realtime::AsyncRunner`] runs on its own thread.
pub trait RealtimePolicy: Send + 'static {
    type Observation: Send + 'static;
    type Error: std::error::Error + Send + 'static;

    /// Predict a chunk for `observation`, honouring `request` (attention
    /// capture, samples). `guide` is `Some` only under RTC once a chunk is
    /// being executed; the chunk's index 0 is the request tick (README,
    /// "Real-time execution").
    fn predict(
        &mut self,
        observation: &Self::Observation,
        request: &ChunkRequest,
        guide: Option<&Remainder>,
    ) -> Result<PredictedChunk, Self::Error>;
}

/// Runs a synchronous [`ChunkPolicy`] in the asynchronous runner, ignoring
/// the guide (fine for the aggregate overlaps; under RTC the switch jumps).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IgnoreGuide<P>(pub P);

impl<P> RealtimePolicy for IgnoreGuide<P>
where
    P: ChunkPolicy + Send + 'static,
    P::Observation: Send + 'static,
    P::Error: Send,
{
    type Observation = P::Observation;
    type Error = P::Error;

    fn predict(
        &mut self,
        observation: &P::Observation,
        request: &ChunkRequest,
        _guide: Option<&Remainder>,
    ) -> Result<PredictedChunk, P::Error> {
        self.0.predict(observation, request)
    }
}

pub(crate) struct Job<O> {
    pub(crate) observation: O,
    pub(crate) guide: Option<Remainder>,
}

/// A chunk ready to merge: `p×d` actions whose first `horizon` rows are the
/// strategy's decision and the rest the predicted chunk's tail.
#[derive(Debug)]
pub(crate) struct Arrival {
    pub(crate) actions: Vec<f32>,
    pub(crate) prediction_horizon: usize,
    pub(crate) action_dim: usize,
    pub(crate) horizon: usize,
}

#[derive(Debug)]
pub(crate) enum Failure<E> {
    Policy(E),
    InvalidChunk(HorizonError),
    Strategy(HorizonError),
    HorizonOutOfRange {
        horizon: usize,
        prediction_horizon: usize,
    },
    NonFiniteAction {
        row: usize,
        col: usize,
    },
    /// The thread is gone (the policy or strategy panicked).
    Died,
}

pub(crate) type Reply<E> = Result<Arrival, Failure<E>>;

/// The thread's body: one reply per job until the runner hangs up; hands the
/// policy and strategy back when it ends.
pub(crate) fn serve<P, S>(
    mut policy: P,
    mut strategy: S,
    jobs: Receiver<Job<P::Observation>>,
    replies: Sender<Reply<P::Error>>,
) -> (P, S)
where
    P: RealtimePolicy,
    S: HorizonStrategy,
{
    for job in jobs.iter() {
        let reply = predict_one(&mut policy, &mut strategy, &job);
        // The runner is gone only while being dropped; nothing to tell it.
        if replies.send(reply).is_err() {
            break;
        }
    }
    (policy, strategy)
}

fn predict_one<P: RealtimePolicy, S: HorizonStrategy>(
    policy: &mut P,
    strategy: &mut S,
    job: &Job<P::Observation>,
) -> Reply<P::Error> {
    let request = strategy.request();
    let chunk = policy
        .predict(&job.observation, &request, job.guide.as_ref())
        .map_err(Failure::Policy)?;
    chunk.validate().map_err(Failure::InvalidChunk)?;
    let (p, d) = (chunk.prediction_horizon, chunk.action_dim);
    let decision = strategy.decide(&chunk).map_err(Failure::Strategy)?;
    if decision.horizon == 0
        || decision.horizon > p
        || decision.action_dim != d
        || decision.actions.len() != decision.horizon * d
    {
        return Err(Failure::HorizonOutOfRange {
            horizon: decision.horizon,
            prediction_horizon: p,
        });
    }
    // The tail past the horizon is executed only when the next chunk is late;
    // it comes from the predicted chunk (for UncertaintyProxy the prefix is
    // the sample mean and the tail `chunk.actions`' own rows).
    let mut actions = decision.actions;
    actions.extend_from_slice(&chunk.actions[decision.horizon * d..]);
    // A NaN sent to a motor, or blended into the next chunk, does harm far
    // from its cause; reject it here where it can still be named.
    if let Some(at) = actions.iter().position(|a| !a.is_finite()) {
        return Err(Failure::NonFiniteAction {
            row: at / d,
            col: at % d,
        });
    }
    Ok(Arrival {
        actions,
        prediction_horizon: p,
        action_dim: d,
        horizon: decision.horizon,
    })
}
