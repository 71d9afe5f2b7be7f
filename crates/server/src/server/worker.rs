//! The inference worker: owns the policy and answers queued jobs in order.

use crate::observation::WireObservation;
use crate::protocol::{PolicyReply, RequestError, ServedPolicy, ServerTiming};
use crate::server::config::{ShutdownHandle, Slot};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::mpsc;
use std::time::Instant;

pub(super) struct Job<'q> {
    pub(super) obs: WireObservation,
    pub(super) enqueued: Instant,
    pub(super) reply: mpsc::Sender<Result<(PolicyReply, ServerTiming), RequestError>>,
    /// The job's place in the bounded queue, held until its answer is ready.
    pub(super) slot: Slot<'q>,
}

pub(super) fn worker<P: ServedPolicy>(
    policy: &mut P,
    jobs: mpsc::Receiver<Job>,
    shutdown: &ShutdownHandle,
) {
    for job in jobs {
        let Job {
            obs,
            enqueued,
            reply,
            slot,
        } = job;
        if shutdown.is_triggered() {
            drop(slot);
            let _ = reply.send(Err(RequestError::Internal(
                "server is shutting down".into(),
            )));
            continue;
        }
        let queue_ms = enqueued.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        // A panic is caught here and answered like an error, so the worker (and the queue
        // behind it) lives on; the policy is asked again on the next job as it is.
        let result = catch_unwind(AssertUnwindSafe(|| policy.infer(&obs)));
        let infer_ms = t.elapsed().as_secs_f64() * 1e3;
        let result = match result {
            Ok(r) => r,
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                log::error!("policy panicked: {msg}");
                Err(RequestError::Internal(format!("policy panicked: {msg}")))
            }
        };
        let result = result.and_then(|r| r.validate().map(|_| r));
        let timing = ServerTiming {
            infer_ms,
            queue_ms,
            prev_total_ms: None,
        };
        // Freed before the answer leaves, so a client that sends its next request as soon as
        // it reads this reply never finds its own place still taken.
        drop(slot);
        let _ = reply.send(result.map(|r| (r, timing)));
    }
}
