//! `modbots-worker`: the worker's binary. It parses the command line, installs logging and, for
//! `serve`, turns SIGTERM and Ctrl-C into the server's shutdown; everything else lives in the
//! library.

use clap::Parser;
use modbots_worker::cli::{Cli, run};
use std::process::ExitCode;

/// Completes at the first SIGTERM or SIGINT. The handlers are installed when it is first polled,
/// which only `serve` does, so every other command keeps the default (die at once on Ctrl-C).
async fn stop_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    let (Ok(mut term), Ok(mut int)) = (
        signal(SignalKind::terminate()),
        signal(SignalKind::interrupt()),
    ) else {
        tracing::error!("cannot install the signal handlers; stop this worker with SIGKILL");
        return std::future::pending().await;
    };
    tokio::select! {
        _ = term.recv() => {}
        _ = int.recv() => {}
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let _log = modbots_common::logging::init("modbots-worker");
    match run(cli, stop_signal()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("modbots-worker: {e}");
            ExitCode::from(2)
        }
    }
}
