//! Stopping a run early and cleanly: on SIGUSR1 (Slurm's pre-walltime signal, see
//! `deploy/slurm/`), SIGTERM or SIGINT, a run takes no new job, lets the episodes in flight end,
//! leaves the generation in progress uncommitted (it is recomputed identically on resume),
//! marks the store `interrupted` and closes it. Killing the master would also lose nothing
//! committed; stopping this way also closes the store and the register entry properly.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A shared request to stop, set by a signal or by [`Stop::request`].
#[derive(Debug, Clone, Default)]
pub struct Stop(Arc<AtomicBool>);

impl Stop {
    /// A stop that only [`Stop::request`] sets.
    pub fn new() -> Stop {
        Stop::default()
    }

    /// A stop that SIGUSR1, SIGTERM and SIGINT set. A second SIGINT or SIGTERM while stopping
    /// ends the process at once, for a user who does not want to wait for the episodes in
    /// flight.
    pub fn on_signals() -> std::io::Result<Stop> {
        use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};
        let stop = Stop::new();
        for signal in [SIGINT, SIGTERM] {
            // Registered first, so it fires only when the flag is already set.
            signal_hook::flag::register_conditional_shutdown(signal, 130, stop.0.clone())?;
        }
        for signal in [SIGUSR1, SIGINT, SIGTERM] {
            signal_hook::flag::register(signal, stop.0.clone())?;
        }
        Ok(stop)
    }

    /// Asks the run to stop.
    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether a stop was asked for.
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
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

/// The error of a run stopped by [`Stop`]: nothing failed, and `modbots resume` continues it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("stopped on request (a signal) before the generation in progress was committed")]
pub struct Stopped;
