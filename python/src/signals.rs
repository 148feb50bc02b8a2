//! Running Rust work without the GIL while Python's signal handlers still run.
//!
//! A long evaluation or run happens on a thread of its own; the calling thread releases the
//! GIL and wakes at least every 100 ms to let Python run its signal handlers. When one raises
//! (Ctrl-C's `KeyboardInterrupt`), the work is asked to stop, is waited for (it ends cleanly: a
//! run leaves its store as `modbots run` does on SIGINT), and then the exception propagates.
//!
//! The work may report progress: each report is handed to a Python callback on the calling
//! thread, and the work waits until the callback has returned, so a callback sees every report
//! in order and an exception it raises stops the work before it goes on.

use pyo3::prelude::*;
use std::sync::mpsc;
use std::time::Duration;

/// How often the waiting thread lets Python check for signals.
const TICK: Duration = Duration::from_millis(100);

enum Message<T, P> {
    Progress(P),
    Done(T),
}

/// The work's side of progress reporting.
pub(crate) struct Progress<T, P> {
    send: mpsc::Sender<Message<T, P>>,
    handled: mpsc::Receiver<()>,
}

impl<T, P> Progress<T, P> {
    /// Hands `report` to the callback and waits until it has been handled.
    pub(crate) fn report(&self, report: P) {
        if self.send.send(Message::Progress(report)).is_ok() {
            // The waiting thread answers every report, also after an exception.
            let _ = self.handled.recv();
        }
    }
}

/// Runs `work` on a scoped thread, without the GIL. `stop` is called once if a signal handler
/// or `on_progress` raises; that exception is returned after `work` has ended.
pub(crate) fn run_interruptible<T: Send, P: Send>(
    py: Python<'_>,
    work: impl FnOnce(&Progress<T, P>) -> T + Send,
    stop: impl Fn(),
    mut on_progress: impl FnMut(Python<'_>, P) -> PyResult<()>,
) -> PyResult<T> {
    std::thread::scope(|scope| {
        let (send, mut receive) = mpsc::channel();
        let (ack, handled) = mpsc::channel();
        let progress = Progress {
            send: send.clone(),
            handled,
        };
        scope.spawn(move || {
            let result = work(&progress);
            // The receiver outlives the thread; a failed send cannot happen.
            let _ = progress.send.send(Message::Done(result));
        });
        drop(send);
        let mut raised: Option<PyErr> = None;
        loop {
            // The receiver is not Sync: it goes to the GIL-free side and back.
            let got;
            (got, receive) = py.detach(move || (receive.recv_timeout(TICK), receive));
            match got {
                Ok(Message::Done(result)) => {
                    return match raised {
                        Some(e) => Err(e),
                        None => Ok(result),
                    };
                }
                Ok(Message::Progress(report)) => {
                    if raised.is_none()
                        && let Err(e) = on_progress(py, report)
                    {
                        stop();
                        raised = Some(e);
                    }
                    let _ = ack.send(());
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if raised.is_none()
                        && let Err(e) = py.check_signals()
                    {
                        stop();
                        raised = Some(e);
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    // The work panicked; the scope re-raises its panic on exit.
                    return Err(pyo3::exceptions::PyRuntimeError::new_err(
                        "the work thread panicked",
                    ));
                }
            }
        }
    })
}
