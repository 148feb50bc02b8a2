//! `modbots-worker`: the worker's binary. It parses the command line, installs logging, builds
//! the process's one runtime and, for `serve`, turns SIGTERM and Ctrl-C into the server's
//! shutdown; everything else lives in the library.

use clap::Parser;
use modbots_worker::cli::{Cli, run};
use std::future::Future;
use std::pin::Pin;
use std::process::ExitCode;

/// What ends `serve`: the first SIGTERM or SIGINT, registered at once (inside the runtime), so
/// that none arriving from here on takes its default action. Only `serve` registers them; every
/// other command keeps the default (die at once on Ctrl-C).
fn stop_signal() -> std::io::Result<impl Future<Output = ()> + Send + 'static> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate())?;
    let mut int = signal(SignalKind::interrupt())?;
    Ok(async move {
        tokio::select! {
            _ = term.recv() => {}
            _ = int.recv() => {}
        }
    })
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let _log = modbots_common::logging::init("modbots-worker");
    // Multi-threaded: the gRPC side of `serve`; episodes run on the service's own threads.
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("modbots-worker: cannot start the runtime: {e}");
            return ExitCode::from(2);
        }
    };
    let _entered = runtime.enter();
    let shutdown: Pin<Box<dyn Future<Output = ()> + Send>> = if cli.serves() {
        match stop_signal() {
            Ok(s) => Box::pin(s),
            Err(e) => {
                eprintln!("modbots-worker: cannot install the signal handlers: {e}");
                return ExitCode::from(2);
            }
        }
    } else {
        Box::pin(std::future::pending())
    };
    match run(cli, runtime.handle(), shutdown) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("modbots-worker: {e}");
            ExitCode::from(2)
        }
    }
}
