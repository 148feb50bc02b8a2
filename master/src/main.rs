//! `modbots`: the master's binary. It parses the command line, installs logging, builds the
//! process's one runtime, turns signals into the process's stop for the commands that stop
//! cleanly, runs the command and exits with its status. Everything else lives in the library.

use clap::Parser;
use modbots_master::Stop;
use modbots_master::cli::{Cli, Context, run};
use std::process::ExitCode;

/// Exit status when a second signal ends the process at once (128 + SIGINT).
const EXIT_SIGNALLED: i32 = 130;

/// The signals that stop a command cleanly, registered at once (so that none arriving from
/// here on takes its default action).
struct Signals {
    term: tokio::signal::unix::Signal,
    int: tokio::signal::unix::Signal,
    usr1: tokio::signal::unix::Signal,
}

impl Signals {
    /// Registers SIGTERM, SIGINT and SIGUSR1; must run inside the runtime.
    fn register() -> std::io::Result<Signals> {
        use tokio::signal::unix::{SignalKind, signal};
        Ok(Signals {
            term: signal(SignalKind::terminate())?,
            int: signal(SignalKind::interrupt())?,
            usr1: signal(SignalKind::user_defined1())?,
        })
    }

    /// Requests `stop` at the first SIGUSR1 (Slurm's pre-walltime signal), SIGTERM or SIGINT; a
    /// second SIGTERM or SIGINT while stopping ends the process at once, for a user who does
    /// not want to wait for the episodes in flight (nothing committed is lost either way).
    async fn stop_on_first(mut self, stop: Stop) {
        tokio::select! {
            _ = self.term.recv() => {}
            _ = self.int.recv() => {}
            _ = self.usr1.recv() => {}
        }
        stop.request();
        tokio::select! {
            _ = self.term.recv() => {}
            _ = self.int.recv() => {}
        }
        std::process::exit(EXIT_SIGNALLED);
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let log = modbots_common::logging::init("modbots");
    // Multi-threaded, so that a command's synchronous parts (a run loop's thread) can wait on
    // async work with `Handle::block_on` while the runtime's own threads drive it.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cli.runtime_threads())
        .enable_all()
        .build();
    let runtime = match runtime {
        Ok(r) => r,
        Err(e) => {
            eprintln!("modbots: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let stop = Stop::new();
    let cx = Context {
        runtime: runtime.handle().clone(),
        stop: stop.clone(),
        log,
    };
    let code = {
        // Async parts of the command (the scheduler, clients) find the runtime from here.
        let _entered = runtime.enter();
        if cli.stops_cleanly() {
            match Signals::register() {
                Ok(signals) => {
                    runtime.spawn(signals.stop_on_first(stop));
                }
                Err(e) => {
                    eprintln!("modbots: cannot install the signal handlers: {e}");
                    return ExitCode::FAILURE;
                }
            }
        }
        run(cli, &cx)
    };
    // Tasks still running (local workers' supervisors) end here; their children are killed.
    runtime.shutdown_timeout(std::time::Duration::from_secs(5));
    code
}
