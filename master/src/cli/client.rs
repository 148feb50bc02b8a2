//! The experiment service from the command line: `serve` starts it; `submit`, `list`, `watch`,
//! `cancel` and `results` are its clients.

use super::{Context, EXIT_INVALID, EXIT_STOPPED};
use crate::scheduler::WorkerPool;
use crate::service::client::{
    DEFAULT_SERVER, Follow, ResultsView, ServiceClient, WatchEvent, default_request_id,
};
use crate::service::{HttpOptions, ServeOptions, run};
use crate::store::ExperimentState;
use anyhow::Context as _;
use clap::Args;
use modbots_proto::auth::Token;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Debug, Args)]
pub(crate) struct ServeArgs {
    /// Address to listen on. Anything but loopback requires a token.
    #[arg(long, default_value = DEFAULT_SERVER)]
    listen: std::net::SocketAddr,
    /// Data directory: the experiment table and one run directory per experiment.
    #[arg(long, default_value = "runs/service")]
    data: PathBuf,
    /// File holding the token (else `MODBOTS_TOKEN`): required of every client, presented to
    /// the workers.
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Require the token for the health service too (by default probes need none).
    #[arg(long)]
    protect_health: bool,
    /// Local worker processes to start (default 2, 0 for none: workers then only join with
    /// `modbots-worker serve --master`), unless --workers is given.
    #[arg(long, conflicts_with = "workers")]
    local_workers: Option<usize>,
    /// Threads per local worker process.
    #[arg(long, default_value_t = 1)]
    worker_threads: usize,
    /// Remote gRPC workers (host:port,host:port,...).
    #[arg(long, value_delimiter = ',')]
    workers: Vec<String>,
    /// Seconds a worker may take for one evaluation before its job is re-dispatched.
    #[arg(long, default_value_t = 300)]
    job_timeout: u64,
    /// At most this many experiments run at once; the others wait, queued, and start in
    /// submission order (default: no limit).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    max_running: Option<u64>,
    /// Serve the dashboard, a web UI of the service, on this address (`--http` alone:
    /// 127.0.0.1:8080). Anything but loopback requires a token, which a browser exchanges
    /// once for a session cookie.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8080")]
    http: Option<std::net::SocketAddr>,
    /// A host name the dashboard may be addressed by (besides IP addresses and `localhost`),
    /// e.g. the node's DNS name; requests naming any other host are refused. Repeatable.
    #[arg(long = "http-host", value_name = "NAME", requires = "http")]
    http_hosts: Vec<String>,
}

pub(crate) fn serve_main(args: ServeArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    let token = match Token::load(args.token_file.as_deref()) {
        Ok(t) => t,
        Err(why) => return super::run::invalid(why),
    };
    if let Err(why) = modbots_proto::auth::check_exposure(args.listen, token.as_ref()) {
        return super::run::invalid(why);
    }
    if let Some(http) = args.http
        && let Err(why) = modbots_proto::auth::check_exposure(http, token.as_ref())
    {
        return super::run::invalid(format!("--http: {why}"));
    }
    if let Some(bad) = args.http_hosts.iter().find(|h| {
        h.is_empty()
            || !h
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'-')
    }) {
        return super::run::invalid(format!(
            "--http-host {bad:?}: a host name is letters, digits, dots and hyphens"
        ));
    }
    std::fs::create_dir_all(&args.data)
        .with_context(|| format!("cannot create {}", args.data.display()))?;
    super::run::start_log(cx, &args.data.join("serve.log"))?;
    cx.runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("cannot listen on {}", args.listen))?;
        let http = match args.http {
            Some(address) => Some(HttpOptions {
                listener: tokio::net::TcpListener::bind(address)
                    .await
                    .with_context(|| format!("cannot listen on {address} (--http)"))?,
                hosts: args.http_hosts.clone(),
            }),
            None => None,
        };
        let (addresses, local) = match local_workers(&args, token.as_ref()).await? {
            Ok(l) => l,
            Err(why) => return super::run::invalid(why),
        };
        // The service's pool stays open: workers may join (`modbots-worker serve --master`).
        let pool = WorkerPool::open(Duration::from_secs(args.job_timeout.max(1)));
        for address in &addresses {
            if let Err(e) = pool.add_worker(address, token.as_ref()).await {
                return super::run::invalid(format!("{e:#}"));
            }
        }
        tracing::info!(
            "{} workers ({} threads): {}",
            addresses.len(),
            pool.threads(),
            addresses.join(", ")
        );
        let options = ServeOptions {
            data: args.data.clone(),
            token,
            protect_health: args.protect_health,
            max_running: args.max_running.map(|m| m as usize),
            http,
        };
        run(listener, options, pool, cx.stop.stopped()).await?;
        shut_down(local).await;
        Ok(ExitCode::SUCCESS)
    })
}

/// Local worker processes, in a build with the simulator.
#[cfg(feature = "simulator")]
type Children = crate::scheduler::LocalWorkers;
/// Without the simulator there are none.
#[cfg(not(feature = "simulator"))]
type Children = std::convert::Infallible;

/// The workers `serve` starts with: the addresses to add to the pool, and the local worker
/// processes behind them (none with `--workers` or `--local-workers 0`).
#[cfg(feature = "simulator")]
async fn local_workers(
    args: &ServeArgs,
    token: Option<&Token>,
) -> anyhow::Result<Result<(Vec<String>, Option<Children>), String>> {
    if !args.workers.is_empty() || args.local_workers == Some(0) {
        return Ok(Ok((args.workers.clone(), None)));
    }
    let workers = Children::start(
        args.local_workers.unwrap_or(2),
        args.worker_threads.max(1),
        token,
    )
    .await?;
    Ok(Ok((workers.addresses().to_vec(), Some(workers))))
}

/// Without the simulator `serve` starts no local worker; it says so unless told to start none.
#[cfg(not(feature = "simulator"))]
async fn local_workers(
    args: &ServeArgs,
    _: Option<&Token>,
) -> anyhow::Result<Result<(Vec<String>, Option<Children>), String>> {
    if !args.workers.is_empty() || args.local_workers == Some(0) {
        return Ok(Ok((args.workers.clone(), None)));
    }
    Ok(Err(super::needs_simulator(
        "serve with local worker processes (give --local-workers 0 for joining workers only)",
    )))
}

/// Stops the local worker processes and waits until they are gone.
async fn shut_down(children: Option<Children>) {
    #[cfg(feature = "simulator")]
    if let Some(c) = children {
        c.shut_down().await;
    }
    #[cfg(not(feature = "simulator"))]
    if let Some(never) = children {
        match never {}
    }
}

/// How a client reaches the service.
#[derive(Debug, Args)]
pub(crate) struct Connection {
    /// The service's address (default: `MODBOTS_SERVER`, else 127.0.0.1:50051).
    #[arg(long)]
    server: Option<String>,
    /// File holding the service's token (else `MODBOTS_TOKEN`).
    #[arg(long)]
    token_file: Option<PathBuf>,
}

impl Connection {
    async fn connect(&self) -> anyhow::Result<ServiceClient> {
        let token = Token::load(self.token_file.as_deref()).map_err(anyhow::Error::msg)?;
        ServiceClient::connect(self.server.as_deref(), token.as_ref()).await
    }
}

/// Runs one client command on the process's runtime; a refused call is printed with its status
/// and exits with [`EXIT_INVALID`] when it was the request's fault.
fn client<F>(cx: &Context, f: impl FnOnce() -> F) -> anyhow::Result<ExitCode>
where
    F: std::future::Future<Output = anyhow::Result<ExitCode>>,
{
    match cx.runtime.block_on(f()) {
        Ok(code) => Ok(code),
        Err(e) => match e.downcast_ref::<tonic::Status>() {
            Some(status) => {
                eprintln!(
                    "modbots: the service refused: {} ({:?})",
                    status.message(),
                    status.code()
                );
                Ok(ExitCode::from(match status.code() {
                    tonic::Code::InvalidArgument
                    | tonic::Code::NotFound
                    | tonic::Code::AlreadyExists
                    | tonic::Code::FailedPrecondition
                    | tonic::Code::Unauthenticated => EXIT_INVALID,
                    _ => 1,
                }))
            }
            None => Err(e),
        },
    }
}

#[derive(Debug, Args)]
pub(crate) struct SubmitArgs {
    /// The experiment TOML (the `modbots run --config` format).
    spec: PathBuf,
    /// Request id (default: a hash of the spec and name, so submitting the same file again
    /// returns the same experiment).
    #[arg(long)]
    request_id: Option<String>,
    /// A label for the experiment.
    #[arg(long, default_value = "")]
    name: String,
    /// Its share of the workers against the other running experiments (1 to 64): dispatch
    /// slots per worker thread. Results never depend on it.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    weight: u32,
    #[command(flatten)]
    connection: Connection,
}

pub(crate) fn submit_main(args: SubmitArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    let spec = std::fs::read_to_string(&args.spec)
        .with_context(|| format!("cannot read {}", args.spec.display()))?;
    let request_id = args
        .request_id
        .clone()
        .unwrap_or_else(|| default_request_id(&spec, &args.name));
    client(cx, || async {
        let mut c = args.connection.connect().await?;
        let (id, created) = c
            .submit(request_id, args.name.clone(), spec, args.weight)
            .await?;
        if !created {
            eprintln!("modbots: already submitted as {id}");
        }
        println!("{id}");
        Ok(ExitCode::SUCCESS)
    })
}

#[derive(Debug, Args)]
pub(crate) struct ListArgs {
    /// One JSON object per line instead of a table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    connection: Connection,
}

pub(crate) fn list_main(args: ListArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    client(cx, || async {
        let mut c = args.connection.connect().await?;
        let list = c.list().await?;
        if !args.json {
            println!(
                "{:<10} {:<10} {:<14} {:>6} {:>11} {:>10}  name",
                "id", "state", "controller", "seed", "generation", "best"
            );
        }
        for s in &list {
            if args.json {
                println!("{}", serde_json::to_string(s)?);
                continue;
            }
            println!(
                "{:<10} {:<10} {:<14} {:>6} {:>11} {:>10}  {}",
                s.id,
                s.state_name(),
                s.controller,
                s.seed,
                format!(
                    "{}/{}",
                    s.generation.map_or("-".to_string(), |g| g.to_string()),
                    s.generations
                ),
                s.best_fitness
                    .map_or("-".to_string(), |f| format!("{f:.3}")),
                s.name
            );
        }
        Ok(ExitCode::SUCCESS)
    })
}

#[derive(Debug, Args)]
pub(crate) struct IdArgs {
    /// The experiment's id.
    id: String,
    #[command(flatten)]
    connection: Connection,
}

pub(crate) fn watch_main(args: IdArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    use std::io::IsTerminal;
    client(cx, || async {
        let token =
            Token::load(args.connection.token_file.as_deref()).map_err(anyhow::Error::msg)?;
        let mut follow = Follow::new(args.connection.server.clone(), token, args.id.clone(), 0);
        let mut bar: Option<indicatif::ProgressBar> = None;
        let mut next = 0;
        while let Some(event) = follow.next().await? {
            match event {
                WatchEvent::Generation(g) => {
                    next = g.generation + 1;
                    match &bar {
                        Some(b) => {
                            b.set_position(next);
                            b.set_message(format!(
                                "best-so-far {}",
                                g.best_so_far.map_or("-".into(), |f| format!("{f:.3}"))
                            ));
                        }
                        None => println!("{}", serde_json::to_string(&g)?),
                    }
                }
                WatchEvent::Status(s) => {
                    if bar.is_none() && std::io::stderr().is_terminal() {
                        let b = indicatif::ProgressBar::new(s.generations + 1);
                        b.set_style(
                            indicatif::ProgressStyle::with_template(
                                "{prefix} gen {pos}/{len} {wide_bar} {msg}",
                            )
                            .expect("progress template"),
                        );
                        b.set_prefix(s.id.clone());
                        b.set_position(next);
                        bar = Some(b);
                    }
                    if bar.is_none() {
                        println!("{}", serde_json::to_string(&s)?);
                    }
                    if let Some(final_state) = s.state.filter(|st| st.is_final()) {
                        let state = final_state.name();
                        if let Some(b) = &bar {
                            b.finish_with_message(state.to_string());
                        }
                        eprintln!(
                            "modbots: {} {state}{}",
                            s.id,
                            if s.error.is_empty() {
                                String::new()
                            } else {
                                format!(": {}", s.error)
                            }
                        );
                        return Ok(match final_state {
                            ExperimentState::Finished => ExitCode::SUCCESS,
                            ExperimentState::Cancelled => ExitCode::from(EXIT_STOPPED),
                            _ => ExitCode::FAILURE,
                        });
                    }
                }
            }
        }
        // Follow ends only after a final state, which returned above.
        Ok(ExitCode::FAILURE)
    })
}

pub(crate) fn cancel_main(args: IdArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    client(cx, || async {
        let mut c = args.connection.connect().await?;
        let s = c.cancel(args.id.clone()).await?;
        println!("{}", serde_json::to_string(&s)?);
        Ok(ExitCode::SUCCESS)
    })
}

#[derive(Debug, Args)]
pub(crate) struct ResultsArgs {
    /// The experiment's id.
    id: String,
    /// Print the best genome (of --generation, else the best so far) as a genome document.
    #[arg(long, conflicts_with = "individual")]
    best_genome: bool,
    /// Generation of --individual or --best-genome.
    #[arg(long)]
    generation: Option<u64>,
    /// Print this individual of --generation (default: the last).
    #[arg(long)]
    individual: Option<u32>,
    #[command(flatten)]
    connection: Connection,
}

pub(crate) fn results_main(args: ResultsArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    client(cx, || async {
        let mut c = args.connection.connect().await?;
        if args.generation.is_some() && args.individual.is_none() && !args.best_genome {
            eprintln!("modbots: --generation needs --individual or --best-genome");
            return Ok(ExitCode::from(EXIT_INVALID));
        }
        let r = c
            .results(
                args.id.clone(),
                args.generation,
                args.individual,
                args.best_genome,
            )
            .await?;
        match r {
            ResultsView::Individual(i) if args.best_genome => println!("{}", i.genome_json),
            ResultsView::Individual(i) => println!("{}", serde_json::to_string_pretty(&i)?),
            ResultsView::Generations(generations) => {
                for g in &generations {
                    println!("{}", serde_json::to_string(g)?);
                }
            }
        }
        Ok(ExitCode::SUCCESS)
    })
}
