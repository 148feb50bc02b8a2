//! The experiment service from the command line: `serve` starts it; `submit`, `list`, `watch`,
//! `cancel` and `results` are its clients.

use super::{EXIT_INVALID, EXIT_STOPPED};
use crate::local_workers::LocalWorkers;
use crate::remote::RemotePool;
use crate::service::{ServeOptions, serve};
use crate::wire::{generation_json, individual_json, state_name, status_json};
use anyhow::Context;
use clap::Args;
use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use sha2::Digest;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

/// The address clients use unless told otherwise (also `MODBOTS_SERVER`).
const DEFAULT_SERVER: &str = "127.0.0.1:50051";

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
}

pub(crate) fn serve_main(args: ServeArgs) -> anyhow::Result<ExitCode> {
    let token = match Token::load(args.token_file.as_deref()) {
        Ok(t) => t,
        Err(why) => return super::run::invalid(why),
    };
    if let Err(why) = modbots_proto::auth::check_exposure(args.listen, token.as_ref()) {
        return super::run::invalid(why);
    }
    std::fs::create_dir_all(&args.data)
        .with_context(|| format!("cannot create {}", args.data.display()))?;
    super::run::start_log(&args.data.join("serve.log"))?;
    let mut _children = None;
    let addresses = if args.workers.is_empty() {
        let children = LocalWorkers::start(
            args.local_workers.unwrap_or(2),
            args.worker_threads.max(1),
            token.as_ref(),
        )?;
        let a = children.addresses.clone();
        _children = Some(children);
        a
    } else {
        args.workers.clone()
    };
    // The service's pool stays open: workers may join (`modbots-worker serve --master`).
    let pool = RemotePool::empty(Duration::from_secs(args.job_timeout.max(1)), true)?;
    for address in &addresses {
        if let Err(e) = pool.add_worker(address, token.as_ref()) {
            return super::run::invalid(format!("{e:#}"));
        }
    }
    eprintln!(
        "modbots: {} workers ({} threads): {}",
        addresses.len(),
        pool.threads(),
        addresses.join(", ")
    );
    serve(
        ServeOptions {
            listen: args.listen,
            data: args.data,
            token,
            protect_health: args.protect_health,
        },
        pool,
    )?;
    Ok(ExitCode::SUCCESS)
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

type Client = ExperimentsClient<InterceptedService<Channel, PresentToken>>;

impl Connection {
    async fn connect(&self) -> anyhow::Result<Client> {
        let token = Token::load(self.token_file.as_deref()).map_err(anyhow::Error::msg)?;
        let address = self
            .server
            .clone()
            .or_else(|| std::env::var("MODBOTS_SERVER").ok())
            .unwrap_or_else(|| DEFAULT_SERVER.to_string());
        let uri = if address.contains("://") {
            address.clone()
        } else {
            format!("http://{address}")
        };
        let channel = tonic::transport::Endpoint::from_shared(uri)
            .with_context(|| format!("bad server address {address:?}"))?
            .connect_timeout(Duration::from_secs(10))
            .connect()
            .await
            .with_context(|| format!("cannot reach the modbots service at {address}"))?;
        Ok(ExperimentsClient::with_interceptor(
            channel,
            PresentToken::new(token.as_ref()),
        ))
    }
}

/// Runs one client command on a small runtime; a refused call is printed with its status and
/// exits with [`EXIT_INVALID`] when it was the request's fault.
fn client<F>(f: impl FnOnce() -> F) -> anyhow::Result<ExitCode>
where
    F: std::future::Future<Output = anyhow::Result<ExitCode>>,
{
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    match runtime.block_on(f()) {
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
    #[command(flatten)]
    connection: Connection,
}

pub(crate) fn submit_main(args: SubmitArgs) -> anyhow::Result<ExitCode> {
    let spec = std::fs::read_to_string(&args.spec)
        .with_context(|| format!("cannot read {}", args.spec.display()))?;
    let request_id = args.request_id.clone().unwrap_or_else(|| {
        let mut h = sha2::Sha256::new();
        h.update(spec.as_bytes());
        h.update([0]);
        h.update(args.name.as_bytes());
        let hex: String = h
            .finalize()
            .iter()
            .take(16)
            .map(|b| format!("{b:02x}"))
            .collect();
        format!("spec-{hex}")
    });
    client(|| async {
        let mut c = args.connection.connect().await?;
        let r = c
            .submit(pb::SubmitRequest {
                request_id,
                config_toml: spec,
                name: args.name.clone(),
            })
            .await?
            .into_inner();
        if !r.created {
            eprintln!("modbots: already submitted as {}", r.id);
        }
        println!("{}", r.id);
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

pub(crate) fn list_main(args: ListArgs) -> anyhow::Result<ExitCode> {
    client(|| async {
        let mut c = args.connection.connect().await?;
        let list = c.list(pb::ListRequest {}).await?.into_inner();
        if !args.json {
            println!(
                "{:<10} {:<10} {:<14} {:>6} {:>11} {:>10}  name",
                "id", "state", "controller", "seed", "generation", "best"
            );
        }
        for s in &list.experiments {
            if args.json {
                println!("{}", status_json(s));
                continue;
            }
            println!(
                "{:<10} {:<10} {:<14} {:>6} {:>11} {:>10}  {}",
                s.id,
                state_name(s.state),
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

pub(crate) fn watch_main(args: IdArgs) -> anyhow::Result<ExitCode> {
    use std::io::IsTerminal;
    client(|| async {
        let mut next = 0;
        let mut bar: Option<indicatif::ProgressBar> = None;
        let mut lost = 0;
        loop {
            let attempt = async {
                let mut c = args.connection.connect().await?;
                let mut stream = c
                    .watch(pb::WatchRequest {
                        id: args.id.clone(),
                        from_generation: next,
                    })
                    .await?
                    .into_inner();
                while let Some(event) = stream.message().await? {
                    match event.event {
                        Some(pb::watch_event::Event::Generation(g)) => {
                            next = g.generation + 1;
                            lost = 0;
                            match &bar {
                                Some(b) => {
                                    b.set_position(next);
                                    b.set_message(format!(
                                        "best-so-far {}",
                                        g.best_so_far.map_or("-".into(), |f| format!("{f:.3}"))
                                    ));
                                }
                                None => println!("{}", generation_json(&g)),
                            }
                        }
                        Some(pb::watch_event::Event::Status(s)) => {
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
                                println!("{}", status_json(&s));
                            }
                            let state = state_name(s.state);
                            if matches!(state, "finished" | "cancelled" | "failed") {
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
                                return Ok::<_, anyhow::Error>(Some(match state {
                                    "finished" => ExitCode::SUCCESS,
                                    "cancelled" => ExitCode::from(EXIT_STOPPED),
                                    _ => ExitCode::FAILURE,
                                }));
                            }
                        }
                        None => {}
                    }
                }
                Ok(None)
            };
            match attempt.await {
                Ok(Some(code)) => return Ok(code),
                // The stream ended or broke before a final state: resume from the next
                // generation, a few times, so a restarted service is followed.
                Ok(None) => lost += 1,
                Err(e)
                    if e.downcast_ref::<tonic::Status>().is_some_and(|s| {
                        s.code() != tonic::Code::Unavailable && s.code() != tonic::Code::Unknown
                    }) =>
                {
                    return Err(e);
                }
                Err(e) => {
                    lost += 1;
                    if lost > 30 {
                        return Err(e);
                    }
                }
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
    })
}

pub(crate) fn cancel_main(args: IdArgs) -> anyhow::Result<ExitCode> {
    client(|| async {
        let mut c = args.connection.connect().await?;
        let s = c
            .cancel(pb::CancelRequest {
                id: args.id.clone(),
            })
            .await?
            .into_inner();
        println!("{}", status_json(&s));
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

pub(crate) fn results_main(args: ResultsArgs) -> anyhow::Result<ExitCode> {
    client(|| async {
        let mut c = args.connection.connect().await?;
        if args.generation.is_some() && args.individual.is_none() && !args.best_genome {
            eprintln!("modbots: --generation needs --individual or --best-genome");
            return Ok(ExitCode::from(EXIT_INVALID));
        }
        let r = c
            .results(pb::ResultsRequest {
                id: args.id.clone(),
                generation: args.generation,
                individual: args.individual,
                best_genome: args.best_genome,
            })
            .await?
            .into_inner();
        match r.individual {
            Some(i) if args.best_genome => println!("{}", i.genome_json),
            Some(i) => println!(
                "{}",
                serde_json::to_string_pretty(&individual_json(&i)).expect("json")
            ),
            None => {
                for g in &r.generations {
                    println!("{}", generation_json(g));
                }
            }
        }
        Ok(ExitCode::SUCCESS)
    })
}
