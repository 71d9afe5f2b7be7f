//! The fake policy with scripted latencies and the harness that steps the
//! runner against it (shared by every module of this test).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::Arc;
use std::time::Duration;

use autohorizon::{
    AsyncRunner, ChunkRequest, Decision, HorizonError, HorizonStrategy, Overlap, PredictedChunk,
    RealtimeConfig, RealtimeError, RealtimePolicy, Remainder, StaticHorizon, TickOutput, Trigger,
};

pub(crate) const WAIT: Duration = Duration::from_secs(20);

#[derive(Debug, thiserror::Error)]
pub(crate) enum FakeError {
    #[error("camera unplugged")]
    Camera,
    #[error("the test ended before releasing this result")]
    Closed,
}

/// What the fake policy was asked.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Call {
    pub(crate) obs: u32,
    pub(crate) request: ChunkRequest,
    pub(crate) guide: Option<Remainder>,
}

pub(crate) type Script = fn(call: usize, p: usize, dim: usize) -> Result<Vec<f32>, FakeError>;

/// Row `i` of call `k` is `10k + i` in every dimension (dimension 1 negated).
pub(crate) fn tens(call: usize, p: usize, dim: usize) -> Result<Vec<f32>, FakeError> {
    Ok((0..p)
        .flat_map(|i| {
            let v = (10 * call + i) as f32;
            (0..dim).map(move |j| if j == 1 { -v } else { v })
        })
        .collect())
}

pub(crate) fn camera_fails_on_call_1(
    call: usize,
    p: usize,
    dim: usize,
) -> Result<Vec<f32>, FakeError> {
    if call == 1 {
        return Err(FakeError::Camera);
    }
    tens(call, p, dim)
}

pub(crate) fn nan_on_call_1(call: usize, p: usize, dim: usize) -> Result<Vec<f32>, FakeError> {
    let mut chunk = tens(call, p, dim)?;
    if call == 1 {
        chunk[2] = f32::NAN;
    }
    Ok(chunk)
}

pub(crate) fn panics_on_call_1(call: usize, p: usize, dim: usize) -> Result<Vec<f32>, FakeError> {
    assert!(call != 1, "injected policy panic (expected by the test)");
    tens(call, p, dim)
}

pub(crate) struct Gated {
    pub(crate) p: usize,
    pub(crate) dim: usize,
    pub(crate) calls: usize,
    pub(crate) script: Script,
    pub(crate) gate: Receiver<()>,
    pub(crate) log: Sender<Call>,
    /// Wall-clock time spent after release, to show it does not matter.
    pub(crate) sleep: Duration,
    pub(crate) dropped: Arc<AtomicBool>,
}

impl Drop for Gated {
    fn drop(&mut self) {
        self.dropped.store(true, Ordering::SeqCst);
    }
}

impl RealtimePolicy for Gated {
    type Observation = u32;
    type Error = FakeError;

    fn predict(
        &mut self,
        obs: &u32,
        request: &ChunkRequest,
        guide: Option<&Remainder>,
    ) -> Result<PredictedChunk, FakeError> {
        let _ = self.log.send(Call {
            obs: *obs,
            request: *request,
            guide: guide.cloned(),
        });
        self.gate.recv().map_err(|_| FakeError::Closed)?;
        std::thread::sleep(self.sleep);
        let call = self.calls;
        self.calls += 1;
        let actions = (self.script)(call, self.p, self.dim)?;
        Ok(PredictedChunk::new(actions, self.p, self.dim))
    }
}

/// Steps the runner with observation = tick and releases the k-th request's
/// result so that it is merged exactly `delays[k]` ticks after the request;
/// requests beyond the script are never released. Field order matters: the
/// gate is dropped first, which unblocks the fake so the runner can join.
pub(crate) struct Harness<S> {
    pub(crate) gate: Sender<()>,
    pub(crate) runner: AsyncRunner<Gated, S>,
    pub(crate) calls: Receiver<Call>,
    pub(crate) delays: VecDeque<usize>,
    pub(crate) merge_at: Option<usize>,
    pub(crate) dropped: Arc<AtomicBool>,
}

pub(crate) struct Setup {
    pub(crate) p: usize,
    pub(crate) dim: usize,
    pub(crate) script: Script,
    pub(crate) sleep: Duration,
}

impl Setup {
    pub(crate) fn new(p: usize) -> Self {
        Self {
            p,
            dim: 1,
            script: tens,
            sleep: Duration::ZERO,
        }
    }
    pub(crate) fn dim(mut self, dim: usize) -> Self {
        self.dim = dim;
        self
    }
    pub(crate) fn script(mut self, script: Script) -> Self {
        self.script = script;
        self
    }
    pub(crate) fn sleep(mut self, sleep: Duration) -> Self {
        self.sleep = sleep;
        self
    }
    pub(crate) fn start<S: HorizonStrategy + Send + 'static>(
        self,
        strategy: S,
        config: RealtimeConfig,
        delays: &[usize],
    ) -> Harness<S> {
        let (gate, gate_rx) = mpsc::channel();
        let (log, calls) = mpsc::channel();
        let dropped = Arc::new(AtomicBool::new(false));
        let policy = Gated {
            p: self.p,
            dim: self.dim,
            calls: 0,
            script: self.script,
            gate: gate_rx,
            log,
            sleep: self.sleep,
            dropped: Arc::clone(&dropped),
        };
        Harness {
            gate,
            runner: AsyncRunner::new(policy, strategy, config).unwrap(),
            calls,
            delays: delays.iter().copied().collect(),
            merge_at: None,
            dropped,
        }
    }
}

impl<S: HorizonStrategy + Send + 'static> Harness<S> {
    pub(crate) fn try_step(&mut self) -> Result<TickOutput, RealtimeError<FakeError>> {
        let tick = self.runner.tick();
        if self.merge_at == Some(tick) {
            self.gate.send(()).unwrap();
            assert!(self.runner.wait_ready(WAIT), "no reply for tick {tick}");
            self.merge_at = None;
        }
        let out = self.runner.step(tick as u32)?;
        assert_eq!(out.tick, tick);
        if out.requested {
            self.merge_at = self.delays.pop_front().map(|d| tick + d);
        }
        Ok(out)
    }

    pub(crate) fn step(&mut self) -> TickOutput {
        self.try_step().unwrap()
    }

    /// The first coordinate of each tick's action (`NaN` for no action, which
    /// no expected value equals).
    pub(crate) fn run(&mut self, ticks: usize) -> Vec<f32> {
        (0..ticks)
            .map(|_| self.step().action.map_or(f32::NAN, |a| a[0]))
            .collect()
    }

    /// The first `n` calls the fake received (it logs on its own thread, so
    /// wait for each).
    pub(crate) fn calls(&self, n: usize) -> Vec<Call> {
        (0..n)
            .map(|_| self.calls.recv_timeout(WAIT).expect("call not logged"))
            .collect()
    }
}

/// Hands out a fixed script of horizons (cycled).
pub(crate) struct Scripted(pub(crate) Vec<usize>, pub(crate) usize);

impl HorizonStrategy for Scripted {
    fn request(&self) -> ChunkRequest {
        ChunkRequest::PLAIN
    }
    fn decide(&mut self, chunk: &PredictedChunk) -> Result<Decision, HorizonError> {
        let h = self.0[self.1 % self.0.len()].min(chunk.prediction_horizon);
        self.1 += 1;
        Ok(Decision {
            horizon: h,
            action_dim: chunk.action_dim,
            actions: chunk.actions[..h * chunk.action_dim].to_vec(),
            estimate: None,
        })
    }
}

pub(crate) fn static_h(e: usize) -> StaticHorizon {
    StaticHorizon::new(e).unwrap()
}

/// Element-wise closeness that fails on NaN and on non-finite values.
pub(crate) fn assert_close(actual: &[f32], expected: &[f32], what: &str) {
    assert_eq!(actual.len(), expected.len(), "{what}: length");
    for (i, (&a, &e)) in actual.iter().zip(expected).enumerate() {
        assert!(
            a.is_finite() && (a - e).abs() <= 1e-5,
            "{what}[{i}]: got {a}, expected {e} (all: {actual:?})"
        );
    }
}

pub(crate) fn assert_close_f64(actual: Option<f64>, expected: f64, what: &str) {
    let a = actual.unwrap_or(f64::NAN);
    assert!(
        a.is_finite() && (a - expected).abs() <= 1e-5,
        "{what}: got {actual:?}, expected {expected}"
    );
}

pub(crate) fn threshold(t: f64, overlap: Overlap) -> RealtimeConfig {
    RealtimeConfig::lerobot()
        .with_trigger(Trigger::Threshold(t))
        .with_overlap(overlap)
}
