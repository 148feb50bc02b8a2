//! Local worker processes: `modbots run`'s default evaluators.
//!
//! The master re-executes its own binary with the hidden `worker-serve` subcommand (the worker
//! library's gRPC service), so a fresh clone needs only the `modbots` binary. Each child listens
//! on a loopback port; the master talks to it over gRPC exactly as to a remote worker. A task
//! per child waits for it to exit and restarts it on the same port (its in-flight job is
//! re-dispatched meanwhile, like any lost worker's). Children die with the master: they are
//! killed when the master stops them or drops them, and ask the kernel to send them SIGTERM if
//! the master dies first.

use super::pool::WorkerPool;
use super::{Candidate, Evaluate};
use crate::stop::Stop;
use anyhow::{Context, bail};
use modbots_common::{EvalSettings, Evaluation};
use modbots_proto::auth::{TOKEN_ENV, Token};
use std::process::Stdio;
use std::time::Duration;
use tokio::io::AsyncBufReadExt;
use tokio::process::{Child, Command};

/// The hidden subcommand the children run (`modbots worker-serve`).
const SUBCOMMAND: &str = "worker-serve";

/// A set of supervised local worker processes.
pub struct LocalWorkers {
    /// The workers' addresses (host:port).
    addresses: Vec<String>,
    /// Ends the supervisors, which then kill their children.
    stop: Stop,
    supervisors: Vec<tokio::task::JoinHandle<()>>,
}

async fn spawn(
    listen: &str,
    threads: usize,
    token: Option<&Token>,
) -> anyhow::Result<(Child, String)> {
    let exe = std::env::current_exe().context("cannot find the modbots executable")?;
    let mut command = Command::new(exe);
    // The token goes through the environment, never the command line (which other users see).
    match token {
        Some(t) => command.env(TOKEN_ENV, t.expose()),
        None => command.env_remove(TOKEN_ENV),
    };
    // Its own process group: a terminal's Ctrl-C reaches only the master, which stops the run
    // and then stops its workers (they would otherwise exit first and be restarted).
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
        .kill_on_drop(true)
        .spawn()
        .context("cannot start a local worker")?;
    let mut line = String::new();
    tokio::io::BufReader::new(child.stdout.take().expect("piped stdout"))
        .read_line(&mut line)
        .await
        .context("local worker did not report its address")?;
    let Some(address) = line.trim().strip_prefix("listening on ") else {
        let _ = child.kill().await;
        bail!("local worker failed to start (it printed {line:?})");
    };
    Ok((child, address.to_string()))
}

/// Restarts `child` whenever it exits, until `stop`; then kills it.
async fn supervise(
    mut child: Child,
    address: String,
    threads: usize,
    token: Option<Token>,
    stop: Stop,
) {
    loop {
        tokio::select! {
            status = child.wait() => {
                if stop.requested() {
                    return;
                }
                let status = status.map_or_else(|e| e.to_string(), |s| s.to_string());
                tracing::warn!("local worker {address} exited ({status}); restarting it");
                let mut delay = Duration::from_millis(200);
                loop {
                    match spawn(&address, threads, token.as_ref()).await {
                        Ok((c, _)) => {
                            child = c;
                            break;
                        }
                        Err(e) => tracing::error!("cannot restart local worker {address}: {e:#}"),
                    }
                    tokio::select! {
                        () = tokio::time::sleep(delay) => {}
                        () = stop.stopped() => return,
                    }
                    delay = (delay * 2).min(Duration::from_secs(10));
                }
            }
            () = stop.stopped() => {
                let _ = child.kill().await;
                return;
            }
        }
    }
}

impl LocalWorkers {
    /// Starts `count` workers with `threads` threads each, requiring `token` if given.
    pub async fn start(
        count: usize,
        threads: usize,
        token: Option<&Token>,
    ) -> anyhow::Result<LocalWorkers> {
        // Built as the children start, so that a failure part way drops (and so stops) the
        // ones already started.
        let mut workers = LocalWorkers {
            addresses: Vec::new(),
            stop: Stop::new(),
            supervisors: Vec::new(),
        };
        for _ in 0..count {
            let (child, address) = spawn("127.0.0.1:0", threads, token).await?;
            workers.addresses.push(address.clone());
            workers.supervisors.push(tokio::spawn(supervise(
                child,
                address,
                threads,
                token.cloned(),
                workers.stop.clone(),
            )));
        }
        Ok(workers)
    }

    /// The workers' addresses (host:port).
    pub fn addresses(&self) -> &[String] {
        &self.addresses
    }

    /// Stops every worker and waits until they are gone.
    pub async fn shut_down(mut self) {
        self.stop.request();
        for s in std::mem::take(&mut self.supervisors) {
            let _ = s.await;
        }
    }
}

impl Drop for LocalWorkers {
    fn drop(&mut self) {
        // The supervisors kill their children; if the runtime ends first, dropping a child
        // kills it (`kill_on_drop`).
        self.stop.request();
    }
}

/// Local worker processes and the pool that reaches them: `modbots run`'s default evaluator.
pub struct LocalProcesses {
    pool: WorkerPool,
    workers: LocalWorkers,
}

impl LocalProcesses {
    /// Starts `count` workers of `threads` threads and connects to them.
    pub async fn start(
        count: usize,
        threads: usize,
        token: Option<&Token>,
        deadline: Duration,
    ) -> anyhow::Result<LocalProcesses> {
        let workers = LocalWorkers::start(count, threads, token).await?;
        let pool = WorkerPool::connect(workers.addresses(), deadline, token).await?;
        Ok(LocalProcesses { pool, workers })
    }
}

impl Evaluate for LocalProcesses {
    fn evaluate(
        &self,
        genomes: &[Candidate<'_>],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>> {
        self.pool.evaluate(genomes, settings, stop)
    }

    fn describe(&self) -> String {
        format!(
            "{} local worker processes ({} threads)",
            self.workers.addresses().len(),
            self.pool.threads()
        )
    }
}

/// The body of the hidden subcommand: serve the worker library's Evaluator on `listen` until
/// `shutdown`.
pub async fn serve_child(
    listen: &str,
    threads: usize,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    // Die with the parent: if the master is killed, the kernel sends us SIGTERM.
    // SAFETY: prctl with PR_SET_PDEATHSIG and a signal number has no memory effects.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .with_context(|| format!("cannot listen on {listen}"))?;
    println!("listening on {}", listener.local_addr()?);
    // The parent hands its token (if any) through the environment.
    let access = modbots_worker::service::Access {
        token: Token::load(None).map_err(anyhow::Error::msg)?,
        protect_health: false,
    };
    modbots_worker::service::serve(listener, threads, access, shutdown)
        .await
        .context("worker server")
}
