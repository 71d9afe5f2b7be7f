//! The inference worker: owns the policy and answers queued jobs in order.

use crate::observation::WireObservation;
use crate::protocol::{PolicyReply, RequestError, ServedPolicy, ServerTiming};
use crate::server::config::ShutdownHandle;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::mpsc;
use std::time::Instant;

pub(super) struct Job {
    pub(super) obs: WireObservation,
    pub(super) enqueued: Instant,
    pub(super) reply: mpsc::Sender<Result<(PolicyReply, ServerTiming), RequestError>>,
}

pub(super) fn worker<P: ServedPolicy>(
    policy: &mut P,
    jobs: mpsc::Receiver<Job>,
    shutdown: &ShutdownHandle,
) {
    for job in jobs {
        if shutdown.is_triggered() {
            let _ = job.reply.send(Err(RequestError::Internal(
                "server is shutting down".into(),
            )));
            continue;
        }
        let queue_ms = job.enqueued.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| policy.infer(&job.obs)));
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
        let _ = job.reply.send(result.map(|r| (r, timing)));
    }
}
