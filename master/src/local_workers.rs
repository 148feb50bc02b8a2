//! Local worker processes: `modbots run`'s default evaluators.
//!
//! The master re-executes its own binary with the hidden `worker-serve` subcommand (the worker
//! library's gRPC service), so a fresh clone needs only the `modbots` binary. Each child listens
//! on a loopback port; the master talks to it over gRPC exactly as to a remote worker. A child
//! that dies is restarted on the same port (its in-flight job is re-dispatched meanwhile, like
//! any lost worker's). Children die with the master: they are killed on drop, and ask the kernel
//! to send them SIGTERM if the master dies first.

use anyhow::{Context, bail};
use modbots_proto::auth::{TOKEN_ENV, Token};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The hidden subcommand the children run.
pub const SUBCOMMAND: &str = "worker-serve";

/// A set of supervised local worker processes.
pub struct LocalWorkers {
    children: Arc<Mutex<Vec<(Child, String)>>>,
    stop: Arc<AtomicBool>,
    supervisor: Option<std::thread::JoinHandle<()>>,
    /// The workers' addresses (host:port).
    pub addresses: Vec<String>,
}

fn spawn(listen: &str, threads: usize, token: Option<&Token>) -> anyhow::Result<(Child, String)> {
    let exe = std::env::current_exe().context("cannot find the modbots executable")?;
    let mut command = Command::new(exe);
    // The token goes through the environment, never the command line (which other users see).
    match token {
        Some(t) => command.env(TOKEN_ENV, t.expose()),
        None => command.env_remove(TOKEN_ENV),
    };
    // Its own process group: a terminal's Ctrl-C reaches only the master, which stops the run
    // and then stops its workers (they would otherwise exit first and be restarted).
    use std::os::unix::process::CommandExt;
    command.process_group(0);
    let mut child = command
        .args([
            SUBCOMMAND,
            "--listen",
            listen,
            "--threads",
            &threads.to_string(),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("cannot start a local worker")?;
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("piped stdout"))
        .read_line(&mut line)
        .context("local worker did not report its address")?;
    let Some(address) = line.trim().strip_prefix("listening on ") else {
        let _ = child.kill();
        bail!("local worker failed to start (it printed {line:?})");
    };
    Ok((child, address.to_string()))
}

impl LocalWorkers {
    /// Starts `count` workers with `threads` threads each, requiring `token` if given.
    pub fn start(
        count: usize,
        threads: usize,
        token: Option<&Token>,
    ) -> anyhow::Result<LocalWorkers> {
        let mut children = Vec::new();
        for _ in 0..count {
            children.push(spawn("127.0.0.1:0", threads, token)?);
        }
        let token = token.cloned();
        let addresses = children.iter().map(|c| c.1.clone()).collect();
        let children = Arc::new(Mutex::new(children));
        let stop = Arc::new(AtomicBool::new(false));
        let supervisor = {
            let (children, stop) = (children.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(200));
                    let mut list = children.lock().expect("workers lock");
                    for (child, address) in list.iter_mut() {
                        if let Ok(Some(status)) = child.try_wait() {
                            if stop.load(Ordering::Relaxed) {
                                return;
                            }
                            eprintln!(
                                "modbots: local worker {address} exited ({status}); restarting it"
                            );
                            match spawn(address, threads, token.as_ref()) {
                                Ok((c, _)) => *child = c,
                                Err(e) => eprintln!(
                                    "modbots: cannot restart local worker {address}: {e:#}"
                                ),
                            }
                        }
                    }
                }
            })
        };
        Ok(LocalWorkers {
            children,
            stop,
            supervisor: Some(supervisor),
            addresses,
        })
    }
}

impl Drop for LocalWorkers {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(s) = self.supervisor.take() {
            let _ = s.join();
        }
        for (child, _) in self.children.lock().expect("workers lock").iter_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The body of the hidden subcommand: serve the worker library's Evaluator on `listen`.
pub fn serve_child(listen: &str, threads: usize) -> anyhow::Result<()> {
    // Die with the parent: if the master is killed, the kernel sends us SIGTERM.
    // SAFETY: prctl with PR_SET_PDEATHSIG and a signal number has no memory effects.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
    // One thread for the gRPC side; episodes run on the service's evaluation threads.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .with_context(|| format!("cannot listen on {listen}"))?;
        println!("listening on {}", listener.local_addr()?);
        // The parent hands its token (if any) through the environment.
        let access = modbots_worker::service::Access {
            token: Token::load(None).map_err(anyhow::Error::msg)?,
            protect_health: false,
        };
        modbots_worker::service::serve(listener, threads, access)
            .await
            .context("worker server")
    })
}
