//! [`AsyncRunner`]: one action per control tick from a queue, while the policy
//! predicts the next chunk on its own thread. The tick-level rules (order of
//! a step, index alignment, triggers, overlap, late chunks) are in the README,
//! "Real-time execution"; the comments here say how the code keeps them.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::thread::{self, JoinHandle};
use std::time::Duration;

use crate::error::HorizonError;
use crate::realtime::config::{RealtimeConfig, StartError, Trigger};
use crate::realtime::queue::TimedQueue;
use crate::realtime::record::{RealtimeChunkRecord, RealtimeRecord};
use crate::realtime::schedule::{delay_aware_switch, DelayEstimator};
use crate::realtime::worker::{serve, Arrival, Failure, Job, RealtimePolicy, Remainder, Reply};
use crate::strategy::HorizonStrategy;

/// Why a step failed. The failing step consumes no tick and takes no action
/// from the queue: call `step` again for this tick's action.
#[derive(Debug, thiserror::Error)]
pub enum RealtimeError<E: std::error::Error + 'static> {
    #[error("policy failed to predict a chunk: {0}")]
    Policy(#[source] E),
    #[error("policy returned a malformed chunk: {0}")]
    InvalidChunk(#[source] HorizonError),
    #[error("horizon strategy rejected the predicted chunk: {0}")]
    Strategy(#[source] HorizonError),
    #[error("strategy decided horizon {horizon} for a chunk of {prediction_horizon} actions; a horizon must lie in [1, p] and its actions must be horizon × action_dim")]
    HorizonOutOfRange {
        horizon: usize,
        prediction_horizon: usize,
    },
    #[error("policy returned a non-finite action at row {row}, dimension {col}; refusing to send it to the robot")]
    NonFiniteAction { row: usize, col: usize },
    #[error("policy switched action dimension from {expected} to {got} mid-rollout; start a new runner between embodiments")]
    ActionDimChanged { expected: usize, got: usize },
    #[error(
        "the policy thread has stopped (the policy or the strategy panicked); start a new runner"
    )]
    WorkerDied,
}

/// Where a tick's action came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionSource {
    /// No chunk has arrived yet: there is no action; hold the robot yourself.
    Startup,
    /// The queue's action for this timestep.
    Queue { timestep: usize },
    /// The queue was empty: the last action again (a late tick).
    Held,
}

/// One control tick.
#[derive(Debug, Clone, PartialEq)]
pub struct TickOutput {
    /// The runner's tick counter for this step (0-based).
    pub tick: usize,
    /// The action to apply; `None` only before the first chunk arrived.
    pub action: Option<Vec<f32>>,
    pub source: ActionSource,
    /// A chunk was merged at the start of this tick.
    pub arrived: bool,
    /// This tick's observation was sent to the policy.
    pub requested: bool,
}

#[derive(Debug, Clone, Copy)]
struct InFlight {
    tick: usize,
    obs_timestep: usize,
}

/// Runs a [`RealtimePolicy`] and a [`HorizonStrategy`] on a thread of their
/// own; [`AsyncRunner::step`] hands out one action per tick and never waits
/// for them. Dropping the runner closes the job channel and joins the thread
/// (waiting for an inference in progress to return).
pub struct AsyncRunner<P: RealtimePolicy, S> {
    config: RealtimeConfig,
    jobs: Option<Sender<Job<P::Observation>>>,
    replies: Receiver<Reply<P::Error>>,
    worker: Option<JoinHandle<(P, S)>>,
    /// A reply [`AsyncRunner::wait_ready`] received, merged by the next step.
    buffered: Option<Reply<P::Error>>,
    in_flight: Option<InFlight>,
    dead: bool,
    queue: TimedQueue,
    /// Timestep of the last action taken from the queue (lerobot's `latest_action`).
    latest_executed: Option<usize>,
    last_action: Option<Vec<f32>>,
    estimator: DelayEstimator,
    /// Largest `p` received (lerobot's `action_chunk_size`).
    max_chunk: usize,
    tick: usize,
    record: RealtimeRecord,
}

impl<P, S> AsyncRunner<P, S>
where
    P: RealtimePolicy,
    S: HorizonStrategy + Send + 'static,
{
    /// Validate `config` and start the policy thread. Nothing is predicted
    /// until the first step sends its observation.
    pub fn new(policy: P, strategy: S, config: RealtimeConfig) -> Result<Self, StartError> {
        config.validate()?;
        let (jobs, job_rx) = mpsc::channel();
        let (reply_tx, replies) = mpsc::channel();
        let worker = thread::Builder::new()
            .name("autohorizon-policy".into())
            .spawn(move || serve(policy, strategy, job_rx, reply_tx))
            .map_err(StartError::Spawn)?;
        Ok(Self {
            config,
            jobs: Some(jobs),
            replies,
            worker: Some(worker),
            buffered: None,
            in_flight: None,
            dead: false,
            queue: TimedQueue::default(),
            latest_executed: None,
            last_action: None,
            estimator: DelayEstimator::new(config.delay_window),
            max_chunk: 0,
            tick: 0,
            record: RealtimeRecord::default(),
        })
    }

    /// This tick's action; `observation` is sent to the policy if this tick
    /// requests a chunk, otherwise dropped.
    pub fn step(
        &mut self,
        observation: P::Observation,
    ) -> Result<TickOutput, RealtimeError<P::Error>> {
        self.step_with(move || observation)
    }

    /// Like [`AsyncRunner::step`], but `observe` is called only when this tick
    /// requests a chunk (as lerobot captures an observation only to send it).
    pub fn step_with(
        &mut self,
        observe: impl FnOnce() -> P::Observation,
    ) -> Result<TickOutput, RealtimeError<P::Error>> {
        if self.dead {
            return Err(RealtimeError::WorkerDied);
        }
        // 1. Merge a reply that is already here; never wait for one.
        let arrived = self.receive()?;
        let tick = self.tick;
        // 2. Take this tick's action.
        let (action, source) = self.take_action();
        if let Some(row) = &action {
            let jump = self.record.push_action(row);
            if arrived {
                if let Some(chunk) = self.record.chunks.last_mut() {
                    chunk.velocity_jump = jump;
                }
            }
            self.last_action = Some(row.clone());
        } else {
            self.record.startup_ticks += 1;
        }
        // 3. Decide on a request, looking at the queue after this tick's pop
        //    (lerobot's control loop performs the action, then checks).
        let requested = self.in_flight.is_none() && self.should_request(source);
        if requested {
            self.send_request(tick, observe, action.as_deref());
        }
        self.tick += 1;
        self.record.ticks += 1;
        Ok(TickOutput {
            tick,
            action,
            source,
            arrived,
            requested,
        })
    }

    /// Block until the reply to the request in flight is here (it is merged
    /// by the next step, exactly as if it had arrived during this tick) or
    /// `timeout` passes. `true` if a reply is waiting. For a warm start, and
    /// for tests that script delays in ticks.
    pub fn wait_ready(&mut self, timeout: Duration) -> bool {
        if self.buffered.is_some() {
            return true;
        }
        if self.in_flight.is_none() || self.dead {
            return false;
        }
        match self.replies.recv_timeout(timeout) {
            Ok(reply) => self.buffered = Some(reply),
            Err(RecvTimeoutError::Timeout) => return false,
            Err(RecvTimeoutError::Disconnected) => self.buffered = Some(Err(Failure::Died)),
        }
        true
    }

    fn receive(&mut self) -> Result<bool, RealtimeError<P::Error>> {
        let Some(in_flight) = self.in_flight else {
            return Ok(false);
        };
        let reply = match self.buffered.take() {
            Some(reply) => reply,
            None => match self.replies.try_recv() {
                Ok(reply) => reply,
                Err(TryRecvError::Empty) => return Ok(false),
                Err(TryRecvError::Disconnected) => Err(Failure::Died),
            },
        };
        // Answered either way: the next step may ask again.
        self.in_flight = None;
        match reply {
            Ok(arrival) => self.merge(arrival, in_flight).map(|()| true),
            Err(failure) => Err(self.surface(failure)),
        }
    }

    fn surface(&mut self, failure: Failure<P::Error>) -> RealtimeError<P::Error> {
        match failure {
            Failure::Policy(e) => RealtimeError::Policy(e),
            Failure::InvalidChunk(e) => RealtimeError::InvalidChunk(e),
            Failure::Strategy(e) => RealtimeError::Strategy(e),
            Failure::HorizonOutOfRange {
                horizon,
                prediction_horizon,
            } => RealtimeError::HorizonOutOfRange {
                horizon,
                prediction_horizon,
            },
            Failure::NonFiniteAction { row, col } => RealtimeError::NonFiniteAction { row, col },
            Failure::Died => {
                self.dead = true;
                RealtimeError::WorkerDied
            }
        }
    }

    fn merge(
        &mut self,
        arrival: Arrival,
        in_flight: InFlight,
    ) -> Result<(), RealtimeError<P::Error>> {
        let d = arrival.action_dim;
        match self.record.action_dim {
            Some(expected) if expected != d => {
                return Err(RealtimeError::ActionDimChanged { expected, got: d })
            }
            _ => self.record.action_dim = Some(d),
        }
        // Requests are sent at the end of a step and replies merged at the
        // start of a later one, so the delay is at least 1.
        let delay = self.tick - in_flight.tick;
        self.estimator.record(delay);
        let delay_estimate = self.estimator.estimate().unwrap_or(delay);
        let stale = self.queue.merge(
            &arrival.actions,
            d,
            in_flight.obs_timestep,
            self.latest_executed,
            self.config.overlap,
        );
        let p = arrival.prediction_horizon;
        let plan = delay_aware_switch(arrival.horizon, p, stale, delay_estimate, self.config.slack);
        self.max_chunk = self.max_chunk.max(p);
        self.record.chunks.push(RealtimeChunkRecord {
            request_tick: in_flight.tick,
            arrival_tick: self.tick,
            delay,
            delay_estimate,
            obs_timestep: in_flight.obs_timestep,
            prediction_horizon: p,
            horizon: arrival.horizon,
            stale,
            switch_index: plan.switch_index,
            request_index: plan.request_index,
            reachable: plan.reachable,
            executed: 0,
            overrun: 0,
            late_ticks: 0,
            velocity_jump: None,
        });
        Ok(())
    }

    fn take_action(&mut self) -> (Option<Vec<f32>>, ActionSource) {
        if let Some((timestep, row)) = self.queue.pop() {
            self.latest_executed = Some(timestep);
            if let Some(chunk) = self.record.chunks.last_mut() {
                chunk.executed += 1;
                if timestep.saturating_sub(chunk.obs_timestep) >= chunk.switch_index {
                    chunk.overrun += 1;
                }
            }
            return (Some(row), ActionSource::Queue { timestep });
        }
        match &self.last_action {
            Some(last) => {
                if let Some(chunk) = self.record.chunks.last_mut() {
                    chunk.late_ticks += 1;
                }
                (Some(last.clone()), ActionSource::Held)
            }
            None => (None, ActionSource::Startup),
        }
    }

    fn should_request(&self, source: ActionSource) -> bool {
        let Some(current) = self.record.chunks.last() else {
            return true; // nothing to execute yet: lerobot's first "must go"
        };
        if self.queue.is_empty() {
            return true; // running dry: must go under either trigger
        }
        match self.config.trigger {
            Trigger::Threshold(threshold) => {
                self.queue.len() as f64 / self.max_chunk as f64 <= threshold
            }
            Trigger::Horizon => match source {
                ActionSource::Queue { timestep } => {
                    timestep.saturating_sub(current.obs_timestep) >= current.request_index
                }
                // A held tick leaves the queue empty, handled above.
                ActionSource::Held | ActionSource::Startup => true,
            },
        }
    }

    fn send_request(
        &mut self,
        tick: usize,
        observe: impl FnOnce() -> P::Observation,
        this_tick: Option<&[f32]>,
    ) {
        // lerobot tags the observation with the timestep just executed,
        // `max(latest_action, 0)`; the chunk's index i is that timestep + i.
        let obs_timestep = self.latest_executed.unwrap_or(0);
        let guide = match this_tick {
            Some(row) if self.config.overlap.guides() => {
                let mut actions = row.to_vec();
                for queued in self.queue.rows() {
                    actions.extend_from_slice(queued);
                }
                Some(Remainder {
                    rows: 1 + self.queue.len(),
                    action_dim: row.len(),
                    // A chunk is executing, so a delay was measured; 1 is the
                    // floor a delay can never go under.
                    delay: self.estimator.estimate().unwrap_or(1),
                    actions,
                })
            }
            _ => None,
        };
        let job = Job {
            observation: observe(),
            guide,
        };
        self.record.request_ticks.push(tick);
        self.in_flight = Some(InFlight { tick, obs_timestep });
        if let Some(jobs) = &self.jobs {
            // A closed channel means the thread died; the next step's receive
            // finds the reply channel disconnected and reports it.
            let _ = jobs.send(job);
        }
    }

    /// The next tick's number (= ticks stepped).
    pub fn tick(&self) -> usize {
        self.tick
    }

    /// The delay estimate (max of the last `delay_window` delays), `None`
    /// before the first arrival.
    pub fn delay_estimate(&self) -> Option<usize> {
        self.estimator.estimate()
    }

    /// Tick of the request in flight, if any.
    pub fn in_flight_since(&self) -> Option<usize> {
        self.in_flight.map(|f| f.tick)
    }

    /// Actions queued behind this tick's.
    pub fn queue_len(&self) -> usize {
        self.queue.len()
    }

    pub fn config(&self) -> &RealtimeConfig {
        &self.config
    }

    pub fn record(&self) -> &RealtimeRecord {
        &self.record
    }

    /// Stop the thread and get the policy and strategy back (after an
    /// inference in progress returns). `WorkerDied` if it had panicked.
    pub fn shutdown(mut self) -> Result<(P, S), RealtimeError<P::Error>> {
        self.jobs = None;
        match self.worker.take().map(JoinHandle::join) {
            Some(Ok(parts)) => Ok(parts),
            _ => Err(RealtimeError::WorkerDied),
        }
    }
}

impl<P: RealtimePolicy, S> Drop for AsyncRunner<P, S> {
    fn drop(&mut self) {
        // Closing the job channel ends the thread's loop once the inference
        // in progress (if any) returns; its reply is then simply discarded.
        self.jobs = None;
        if let Some(worker) = self.worker.take() {
            // A panic on the worker was already reported as WorkerDied (or
            // nobody asked); re-raising it inside drop would abort.
            let _ = worker.join();
        }
    }
}
