//! The `modbots-worker` command line: arguments parsed without side effects ([`Cli`]), then
//! run ([`run`]). The binary (`main.rs`) owns logging, signals and the exit status.

use crate::episode::{Probes, evaluate_with};
use clap::{Parser, Subcommand};
use modbots_common::Evaluation;
use modbots_common::format::decode_documents;
use modbots_common::settings::EvalSettingsArgs;
use serde::Serialize;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// modbots-worker: evaluates modbots genomes.
#[derive(Debug, Parser)]
#[command(name = "modbots-worker", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

impl Cli {
    /// Whether the command serves until told to stop (then SIGTERM and Ctrl-C end it cleanly
    /// rather than kill it): only `serve`.
    pub fn serves(&self) -> bool {
        matches!(self.command, Command::Serve { .. })
    }
}

/// Solver settings other than the model's, for studies of speed and joint accuracy
/// (`docs/simulation.md`), and earlier model versions, for comparisons with them. With any
/// setting the results are not a model version's: only `eval` and `bench` take these.
#[derive(Debug, clap::Args)]
struct SolverArgs {
    /// Simulate this model version (default: this build's); alone it gives that version's
    /// results bit for bit, and the flags below change its solver.
    #[arg(long, value_name = "N")]
    model_version: Option<u32>,
    /// Rapier substeps per physics step (model version 2: 1; version 1: 3).
    #[arg(long, value_name = "N")]
    substeps: Option<usize>,
    /// PGS iterations per substep (model version 2: 5; version 1: 2).
    #[arg(long, value_name = "N")]
    pgs_iterations: Option<usize>,
    /// Stabilization iterations per substep (every model version: 1).
    #[arg(long, value_name = "N")]
    stabilization_iterations: Option<usize>,
    /// Speculative joint limits, the vendored rapier's switch: `--speculative-limits` or
    /// `--speculative-limits=false` (model version 2: on; version 1: off).
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    speculative_limits: Option<bool>,
}

impl SolverArgs {
    /// The solver asked for; an unknown model version or a count out of range is refused by
    /// name.
    fn resolve(&self) -> Result<crate::model::Solver, String> {
        use crate::model::{Solver, simulated_versions};
        use modbots_common::ModelVersion;
        let SolverArgs {
            model_version,
            substeps,
            pgs_iterations,
            stabilization_iterations,
            speculative_limits,
        } = *self;
        let base = match model_version {
            None => Solver::MODEL,
            Some(v) => Solver::of(ModelVersion(v)).ok_or_else(|| {
                let known: Vec<String> = simulated_versions().map(|v| v.0.to_string()).collect();
                format!(
                    "--model-version {v}: this build simulates model versions {}",
                    known.join(", ")
                )
            })?,
        };
        let count = |name: &str, value: Option<usize>, min: usize, default: usize| match value {
            None => Ok(default),
            Some(v) if (min..=64).contains(&v) => Ok(v),
            Some(v) => Err(format!("--{name} must be {min} to 64, got {v}")),
        };
        Ok(Solver {
            substeps: count("substeps", substeps, 1, base.substeps)?,
            pgs_iterations: count("pgs-iterations", pgs_iterations, 1, base.pgs_iterations)?,
            stabilization_iterations: count(
                "stabilization-iterations",
                stabilization_iterations,
                0,
                base.stabilization_iterations,
            )?,
            speculative_limits: speculative_limits.unwrap_or(base.speculative_limits),
        })
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate genomes (a JSON document, several, or JSON lines) and print one JSON result per
    /// genome. Invalid genomes get an `invalid` record; the others are still evaluated, and the
    /// exit status is then 2.
    Eval {
        /// Genome file, or - for standard input.
        file: PathBuf,
        /// Write a per-module, per-control-step CSV trace of the (single) genome's episode.
        #[arg(long, value_name = "FILE.csv")]
        trace: Option<PathBuf>,
        /// Simulate with this module friction instead of the model's 0.6, to measure how much
        /// results depend on it (docs/engines.md). The results are then not the model
        /// version's: nothing stores or serves them.
        #[arg(long, value_name = "F", allow_hyphen_values = true)]
        module_friction: Option<f32>,
        #[command(flatten)]
        solver: SolverArgs,
        #[command(flatten)]
        settings: EvalSettingsArgs,
    },
    /// Time full episodes (early stop off) of random bodies on one thread and report the cost
    /// and the joint accuracy as JSON (quote speed as a ratio against a MuJoCo benchmark of the
    /// same bodies measured in the same run; see docs/simulation.md).
    Bench {
        /// Number of bodies.
        #[arg(long, default_value_t = 100)]
        count: u64,
        /// Seed of the bodies.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Controller of the bodies.
        #[arg(long, default_value = "sine")]
        controller: modbots_common::ControllerKind,
        /// Exactly this many modules per body (default: the paper's initial distribution).
        #[arg(long)]
        modules: Option<usize>,
        #[command(flatten)]
        solver: SolverArgs,
    },
    /// Serve the Evaluator gRPC service (stateless; SIGTERM or Ctrl-C stops it gracefully).
    Serve {
        /// Address to listen on (loopback by default).
        #[arg(long, default_value = "127.0.0.1:50061")]
        listen: String,
        /// Episodes in parallel (default: the machine's cores).
        #[arg(long)]
        threads: Option<usize>,
        /// File holding the token every call must present (else `MODBOTS_TOKEN`). Required
        /// unless listening on loopback.
        #[arg(long)]
        token_file: Option<std::path::PathBuf>,
        /// Require the token for the health service too (by default probes need none).
        #[arg(long)]
        protect_health: bool,
        /// Join this master (`modbots serve`): register, heartbeat, and take its jobs. The
        /// token, if any, is presented to the master too.
        #[arg(long)]
        master: Option<String>,
        /// The host:port the master should dial (default: the listening address, with this
        /// host's name for 0.0.0.0).
        #[arg(long, requires = "master")]
        advertise: Option<String>,
    },
    /// Print the evaluation settings that the given file, preset and flags resolve to, as the
    /// TOML [eval] table (the form a settings file takes).
    Settings {
        #[command(flatten)]
        settings: EvalSettingsArgs,
    },
    /// Check this build's evaluations against the golden record (`--check`), or regenerate it
    /// (`--write`, refused when results change under an unchanged model version).
    #[command(hide = true)]
    Golden {
        /// The record to check this build against.
        #[arg(long, conflicts_with = "write", required_unless_present = "write")]
        check: Option<PathBuf>,
        /// The record to (re)write.
        #[arg(long)]
        write: Option<PathBuf>,
        /// Evaluation threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
    },
}

/// Runs a parsed command line on the process's `runtime`. `shutdown` completes when the process
/// is asked to stop (the binary turns SIGTERM and Ctrl-C into it); only `serve` waits on it. The
/// error is the message for the user (exit status 2).
pub fn run(
    cli: Cli,
    runtime: &tokio::runtime::Handle,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<ExitCode, String> {
    match cli.command {
        Command::Eval {
            file,
            trace,
            module_friction,
            solver,
            settings,
        } => eval(&file, trace.as_deref(), module_friction, &solver, &settings),
        Command::Bench {
            count,
            seed,
            controller,
            modules,
            solver,
        } => {
            // Too small a body is refused by `bench::bodies`, which names the distribution's
            // smallest size; too large a one here, before millions of futile draws.
            if count == 0 || modules.is_some_and(|k| k > 50) {
                Err("--count must be at least 1 and --modules at most 50".to_string())
            } else {
                let report = crate::bench::run(&crate::bench::BenchConfig {
                    count,
                    seed,
                    controller,
                    modules,
                    variant: crate::model::Variant {
                        solver: solver.resolve()?,
                        ..crate::model::Variant::MODEL
                    },
                })?;
                println!(
                    "{}",
                    serde_json::to_string_pretty(&report).expect("report serializes")
                );
                Ok(ExitCode::SUCCESS)
            }
        }
        Command::Serve {
            listen,
            threads,
            token_file,
            protect_health,
            master,
            advertise,
        } => serve(
            &listen,
            threads,
            token_file.as_deref(),
            protect_health,
            master.map(|m| (m, advertise)),
            runtime,
            shutdown,
        ),
        Command::Settings { settings } => settings.resolve().map(|s| {
            print!("{}", s.to_toml_document());
            ExitCode::SUCCESS
        }),
        Command::Golden {
            check,
            write,
            threads,
        } => match (check, write) {
            (Some(path), _) => crate::golden::check(&path, threads).map(|(n, version)| {
                println!(
                    "{n} golden evaluations identical to {} ({version})",
                    path.display(),
                );
                ExitCode::SUCCESS
            }),
            (None, Some(path)) => crate::golden::write(&path, threads).map(|said| {
                println!("{said}");
                ExitCode::SUCCESS
            }),
            (None, None) => Err("give --check FILE or --write FILE".into()),
        },
    }
}

/// One line of `eval`'s output. Fields are in alphabetical order, the order this output has
/// always had.
#[derive(Serialize)]
struct EvalRecord<'a> {
    early_stopped: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<&'a str>,
    expressed: &'a [usize],
    expressed_modules: usize,
    fitness: Option<f64>,
    genome_modules: usize,
    sim_steps: Option<u64>,
    status: &'static str,
    stop_time: f64,
    wall_ms: f64,
}

impl<'a> EvalRecord<'a> {
    fn of(e: &'a Evaluation, wall_ms: f64) -> EvalRecord<'a> {
        let Evaluation {
            status,
            fitness,
            expressed,
            genome_modules,
            early_stopped,
            stop_time,
            sim_steps,
        } = e;
        EvalRecord {
            early_stopped: *early_stopped,
            error: status.reason(),
            expressed,
            expressed_modules: expressed.len(),
            fitness: *fitness,
            genome_modules: *genome_modules,
            sim_steps: *sim_steps,
            status: status.name(),
            stop_time: *stop_time,
            wall_ms,
        }
    }
}

/// `eval`'s line for a genome that does not decode.
#[derive(Serialize)]
struct InvalidRecord {
    error: String,
    status: &'static str,
}

fn read_input(path: &Path) -> Result<String, String> {
    let mut text = String::new();
    if path == Path::new("-") {
        std::io::stdin()
            .read_to_string(&mut text)
            .map_err(|e| format!("cannot read standard input: {e}"))?;
    } else {
        text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    }
    Ok(text)
}

fn eval(
    file: &Path,
    trace_path: Option<&Path>,
    module_friction: Option<f32>,
    solver: &SolverArgs,
    args: &EvalSettingsArgs,
) -> Result<ExitCode, String> {
    let settings = args.resolve()?;
    let module_friction = match module_friction {
        None => crate::model::MODULE_FRICTION,
        Some(f) if f.is_finite() && f >= 0.0 => f,
        Some(f) => {
            return Err(format!(
                "--module-friction must be a finite number of at least 0, got {f}"
            ));
        }
    };
    let variant = crate::model::Variant {
        module_friction,
        solver: solver.resolve()?,
    };
    let docs = decode_documents(&read_input(file)?);
    if trace_path.is_some() && docs.len() != 1 {
        return Err(format!(
            "--trace needs exactly one genome, the input has {}",
            docs.len()
        ));
    }
    let mut out = std::io::stdout().lock();
    let mut invalid = false;
    let mut rows = Vec::new();
    for doc in docs {
        let line = match doc {
            Err(e) => {
                invalid = true;
                serde_json::to_string(&InvalidRecord {
                    error: e.to_string(),
                    status: "invalid",
                })
            }
            Ok(genome) => {
                let started = Instant::now();
                let probes = Probes {
                    trace: trace_path.map(|_| &mut rows),
                    variant,
                    ..Probes::default()
                };
                let r = evaluate_with(&genome, &settings, probes);
                let wall_ms = started.elapsed().as_secs_f64() * 1000.0;
                serde_json::to_string(&EvalRecord::of(&r, wall_ms))
            }
        }
        .expect("records serialize");
        writeln!(out, "{line}").map_err(|e| format!("cannot write output: {e}"))?;
    }
    if let Some(path) = trace_path {
        crate::trace::write_csv(path, &rows)?;
    }
    Ok(if invalid {
        ExitCode::from(2)
    } else {
        ExitCode::SUCCESS
    })
}

/// Serves the Evaluator until `shutdown`; with `master` (its address and the address to
/// advertise), also joins that master. Exits 2 if the master refuses the worker.
fn serve(
    listen: &str,
    threads: Option<usize>,
    token_file: Option<&Path>,
    protect_health: bool,
    master: Option<(String, Option<String>)>,
    runtime: &tokio::runtime::Handle,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<ExitCode, String> {
    let threads =
        threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let access = crate::service::Access {
        token: modbots_proto::auth::Token::load(token_file)?,
        protect_health,
    };
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .map_err(|e| format!("cannot listen on {listen}: {e}"))?;
        let addr = listener.local_addr().map_err(|e| e.to_string())?;
        modbots_proto::auth::check_exposure(addr, access.token.as_ref())?;
        // The bound address on stdout, so a parent that asked for port 0 learns the port.
        println!("listening on {addr}");
        tracing::info!("serving on {addr} with {threads} threads");
        let token = access.token.clone();
        let serving = crate::service::serve(listener, threads, access, shutdown);
        match master {
            None => serving.await.map_err(|e| e.to_string()).map(|()| ExitCode::SUCCESS),
            Some((master, advertise)) => {
                let advertise = crate::join::advertised(addr, advertise.as_deref());
                tokio::select! {
                    served = serving => served.map_err(|e| e.to_string()).map(|()| ExitCode::SUCCESS),
                    refused = crate::join::join(master, advertise, threads, token) => {
                        tracing::error!("{refused}");
                        Ok(ExitCode::from(2))
                    }
                }
            }
        }
    })
}
