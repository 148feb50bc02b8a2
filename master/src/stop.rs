//! Stopping work early and cleanly. A [`Stop`] is a cancellation token: the binary cancels the
//! process's root stop on SIGUSR1 (Slurm's pre-walltime signal, see `deploy/slurm/`), SIGTERM or
//! SIGINT; the service gives each experiment a child of its own (cancelled by Cancel, or with
//! the root at shutdown); tests cancel one directly.
//!
//! A stopped run takes no new job, lets the episodes in flight end, leaves the generation in
//! progress uncommitted (it is recomputed identically on resume), marks the store `interrupted`
//! and closes it. Waiting code awaits [`Stop::stopped`]; nothing polls.

use tokio_util::sync::CancellationToken;

/// A shared request to stop.
#[derive(Debug, Clone, Default)]
pub struct Stop(CancellationToken);

impl Stop {
    /// A stop that only [`Stop::request`] (of it or of a parent) sets.
    pub fn new() -> Stop {
        Stop::default()
    }

    /// A stop requested with this one, or on its own.
    pub fn child(&self) -> Stop {
        Stop(self.0.child_token())
    }

    /// Asks the work to stop.
    pub fn request(&self) {
        self.0.cancel();
    }

    /// Whether a stop was asked for.
    pub fn requested(&self) -> bool {
        self.0.is_cancelled()
    }

    /// Completes once a stop is asked for.
    pub async fn stopped(&self) {
        self.0.cancelled().await;
    }

    /// `Err(Stopped)` once a stop was asked for.
    pub fn check(&self) -> Result<(), Stopped> {
        if self.requested() {
            Err(Stopped)
        } else {
            Ok(())
        }
    }
}

/// The error of work stopped by [`Stop`]: nothing failed, and `modbots resume` continues a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("stopped on request (a signal) before the generation in progress was committed")]
pub struct Stopped;
