//! The `modbots` command line: arguments parsed without side effects ([`Cli`]), then run
//! ([`run`]) with the [`Context`] the binary provides. Each command group lives in its own file
//! and returns an exit status; errors that end a command are printed here.

mod client;
mod export;
mod genome;
mod input;
mod migrate;
mod replay;
mod report;
mod run;
mod sweep;

use crate::stop::Stop;
use clap::{Parser, Subcommand};
use modbots_common::logging::LogFile;
use std::path::PathBuf;
use std::process::ExitCode;

/// modbots: co-evolution of bodies and brains of modular robots.
#[derive(Debug, Parser)]
#[command(name = "modbots", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// What the binary gives every command: the process's one runtime, the process's stop (which
/// the binary requests on SIGUSR1, SIGTERM and SIGINT for the commands that
/// [stop cleanly](Cli::stops_cleanly)), and the log file.
pub struct Context {
    /// The runtime every async part of the command runs on.
    pub runtime: tokio::runtime::Handle,
    /// Requested when the process is asked to stop.
    pub stop: Stop,
    /// Where a run's, sweep's or service's log goes once the command names it.
    pub log: LogFile,
}

impl Cli {
    /// Whether a signal should stop this command cleanly (no new job, the episodes in flight
    /// end, nothing committed lost) rather than kill it: the commands that run or serve.
    pub fn stops_cleanly(&self) -> bool {
        match self.command {
            Command::Run(_) | Command::Resume(_) | Command::Sweep(_) | Command::Serve(_) => true,
            #[cfg(feature = "simulator")]
            Command::WorkerServe { .. } => true,
            _ => false,
        }
    }

    /// The runtime threads the command wants. The scheduler only waits on links, and a local
    /// worker's gRPC side only hands jobs to its evaluation threads, so one thread leaves the
    /// cores to the episodes (local workers share this machine). The service answers clients
    /// too, and a campaign's service feeds a whole allocation: its transport and scheduling
    /// take about 30 % of its CPU in `modbots bench-cluster` (`docs/campaign.md`), so it gets
    /// one thread per core, at least two and at most 16.
    pub fn runtime_threads(&self) -> usize {
        match self.command {
            Command::Serve(_) => std::thread::available_parallelism()
                .map_or(2, usize::from)
                .clamp(2, 16),
            _ => 1,
        }
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Create, check, mutate and run genomes without a simulator.
    #[command(subcommand)]
    Genome(genome::GenomeCommand),
    /// Run an experiment: the GA on local worker processes (default 2), remote workers or
    /// threads, stored in SQLite under the run directory.
    Run(run::RunArgs),
    /// Continue a run from its last committed generation (or extend a finished one).
    Resume(run::ResumeArgs),
    /// Export a run's generations and individuals as CSV.
    Export(export::ExportArgs),
    /// Bring run stores written by older builds to this build's schema (compact genomes), in
    /// place; `run`, `resume` and `serve` do this when they open an older store.
    Migrate(migrate::MigrateArgs),
    /// Re-simulate a stored individual and check its result is the stored one, bit for bit.
    Replay(replay::ReplayArgs),
    /// The paper's figures and statistics over stored runs (PNG and SVG figures, stats.md,
    /// stats.csv, runs.csv, changes.csv and an index.html that shows them all).
    Report(report::ReportArgs),
    /// The paper's tuning grid: runs for every (body rate, control rate) pair, then a report
    /// whose heat map names the best pair.
    Sweep(sweep::SweepArgs),
    /// Serve the Experiments gRPC service: clients submit experiments, which run side by side
    /// on one worker pool and resume after a restart.
    Serve(client::ServeArgs),
    /// Submit an experiment TOML to a service; prints its id.
    Submit(client::SubmitArgs),
    /// List a service's experiments.
    List(client::ListArgs),
    /// Follow an experiment until it ends (exit 0 finished, 3 cancelled, 1 failed).
    Watch(client::IdArgs),
    /// Cancel an experiment; its committed generations are kept.
    Cancel(client::IdArgs),
    /// An experiment's per-generation statistics, a stored individual or its best genome.
    Results(client::ResultsArgs),
    /// Measure the scheduler's dispatch rate against null workers: in process, and over
    /// loopback gRPC one call per job and batched, alternating, for a number of rounds.
    BenchScheduler {
        /// Jobs to dispatch to in-process null workers, per round.
        #[arg(long, default_value_t = 200_000)]
        in_process_jobs: usize,
        /// Jobs to dispatch over loopback gRPC, per round and way of dispatching.
        #[arg(long, default_value_t = 20_000)]
        jobs: usize,
        /// Null workers.
        #[arg(long, default_value_t = 4)]
        workers: usize,
        /// Slots per worker (its evaluation threads; in-flight jobs besides the lookahead).
        #[arg(long, default_value_t = 16)]
        threads: u32,
        /// Rounds; the report gives every round and the medians.
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        /// Only genomes of this controller (default: the four in turn).
        #[arg(long)]
        controller: Option<modbots_common::ControllerKind>,
    },
    /// Simulate a campaign on a cluster: this build's `modbots serve` runs many experiments on
    /// simulated workers whose jobs sleep for episode lengths drawn from a stored run; reports
    /// slot utilization, the master's jobs per second, CPU per job and peak memory, and the
    /// makespan against its bounds.
    BenchCluster(BenchClusterArgs),
    /// Measure distribution's cost: the same short run on 2 local worker processes (1 thread
    /// each) and on 2 in-process threads, alternating.
    BenchDistribution {
        /// Controller (paper preset).
        #[arg(long, default_value = "copy")]
        controller: modbots_common::ControllerKind,
        /// Offspring generations.
        #[arg(long, default_value_t = 10)]
        generations: u64,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Population (the paper's 50 by default).
        #[arg(long, default_value_t = 50)]
        population: usize,
        /// Runs of each kind.
        #[arg(long, default_value_t = 2)]
        repeats: usize,
    },
    /// Serve the worker library's Evaluator (the local workers `run` starts).
    #[cfg(feature = "simulator")]
    #[command(name = "worker-serve", hide = true)]
    WorkerServe {
        #[arg(long)]
        listen: String,
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
}

/// Exit status for input that was read but is invalid (bad genome, bad CSV): 2, as for usage
/// errors, so scripts can tell bad input from a crash (1).
pub(crate) const EXIT_INVALID: u8 = 2;

fn print_report(report: impl serde::Serialize) -> ExitCode {
    println!(
        "{}",
        serde_json::to_string_pretty(&report).expect("report serializes")
    );
    ExitCode::SUCCESS
}

/// Exit status of a run stopped on request (a signal) before it finished: nothing failed, and
/// `modbots resume` continues it. Scripts (e.g. `deploy/slurm/modbots.sbatch`) resubmit on it.
pub(crate) const EXIT_STOPPED: u8 = 3;

/// The error of a command that needs the simulator, in a build without it.
#[cfg(not(feature = "simulator"))]
pub(crate) fn needs_simulator(what: &str) -> String {
    format!(
        "{what} needs the simulator, and this modbots was built without it (cargo feature `simulator`)"
    )
}

/// Runs a parsed command line and returns its exit status.
pub fn run(cli: Cli, cx: &Context) -> ExitCode {
    let result = match cli.command {
        Command::Genome(cmd) => genome::run(cmd),
        Command::Run(args) => run::run_main(args, cx),
        Command::Resume(args) => run::resume_main(args, cx),
        Command::Export(args) => export::main(args),
        Command::Migrate(args) => migrate::main(args),
        Command::Replay(args) => replay::main(args),
        Command::Report(args) => report::main(args),
        Command::Sweep(args) => sweep::main(args, cx),
        Command::Serve(args) => client::serve_main(args, cx),
        Command::Submit(args) => client::submit_main(args, cx),
        Command::List(args) => client::list_main(args, cx),
        Command::Watch(args) => client::watch_main(args, cx),
        Command::Cancel(args) => client::cancel_main(args, cx),
        Command::Results(args) => client::results_main(args, cx),
        Command::BenchScheduler {
            in_process_jobs,
            jobs,
            workers,
            threads,
            rounds,
            controller,
        } => cx
            .runtime
            .block_on(crate::bench::scheduler(
                in_process_jobs.max(1),
                jobs.max(1),
                workers.max(1),
                threads.max(1),
                rounds.max(1),
                controller,
            ))
            .map(print_report),
        Command::BenchCluster(args) => match args.resolve() {
            Ok(options) => cx
                .runtime
                .block_on(crate::bench::cluster(options))
                .map(print_report),
            Err(why) => run::invalid(why),
        },
        Command::BenchDistribution {
            controller,
            generations,
            seed,
            population,
            repeats,
        } => {
            let mut config = modbots_common::experiment::ExperimentConfig::paper(controller, seed);
            config.generations = generations;
            config.population = population;
            bench_distribution(config, repeats.max(1), cx)
        }
        #[cfg(feature = "simulator")]
        Command::WorkerServe { listen, threads } => cx
            .runtime
            .block_on(crate::scheduler::serve_child(
                &listen,
                threads,
                cx.stop.stopped(),
            ))
            .map(|()| ExitCode::SUCCESS),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("modbots: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(feature = "simulator")]
fn bench_distribution(
    config: modbots_common::experiment::ExperimentConfig,
    repeats: usize,
    cx: &Context,
) -> anyhow::Result<ExitCode> {
    crate::bench::distribution(config, repeats, &cx.runtime).map(print_report)
}

#[cfg(not(feature = "simulator"))]
fn bench_distribution(
    _: modbots_common::experiment::ExperimentConfig,
    _: usize,
    _: &Context,
) -> anyhow::Result<ExitCode> {
    run::invalid(needs_simulator("bench-distribution"))
}

/// `modbots bench-cluster`'s arguments; the defaults are the documented campaign.
#[derive(Debug, clap::Args)]
struct BenchClusterArgs {
    /// A run directory whose evaluated individuals' episode lengths the sleeps are drawn from.
    #[arg(long, value_name = "RUN_DIR")]
    lengths_from: PathBuf,
    /// Experiments, the four controllers in turn (seeds 1, 2, ... per controller).
    #[arg(long, default_value_t = 256)]
    experiments: usize,
    /// Only experiments of this controller (seeds 1, 2, ...).
    #[arg(long)]
    controller: Option<modbots_common::ControllerKind>,
    /// Population of every experiment.
    #[arg(long, default_value_t = 50)]
    population: usize,
    /// Offspring generations of every experiment.
    #[arg(long, default_value_t = 20)]
    generations: u64,
    /// Simulated workers.
    #[arg(long, default_value_t = 64)]
    workers: usize,
    /// Slots per simulated worker.
    #[arg(long, default_value_t = 32)]
    threads: u32,
    /// Mean sleep of a job, ms.
    #[arg(long, default_value_t = 100.0)]
    mean_ms: f64,
    /// Make one worker in this many slow.
    #[arg(long)]
    slow_every: Option<usize>,
    /// How many times slower a slow worker is.
    #[arg(long, default_value_t = 10.0)]
    slow_factor: f64,
    /// The service's admission limit (`modbots serve --max-running`): at most this many
    /// experiments run at once, the others queued in submission order (default: no limit).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    max_running: Option<u64>,
    /// Scratch directory for the service's data (`service/` and `service.stderr` in it;
    /// default: a fresh directory under the system's temporary one), removed afterwards unless
    /// --keep.
    #[arg(long)]
    scratch: Option<PathBuf>,
    /// Keep the scratch directory.
    #[arg(long)]
    keep: bool,
}

impl BenchClusterArgs {
    /// The options, or what is wrong with the arguments.
    fn resolve(self) -> Result<crate::bench::ClusterOptions, String> {
        let BenchClusterArgs {
            lengths_from,
            experiments,
            controller,
            population,
            generations,
            workers,
            threads,
            mean_ms,
            slow_every,
            slow_factor,
            max_running,
            scratch,
            keep,
        } = self;
        if !(mean_ms.is_finite() && mean_ms > 0.0) {
            return Err(format!(
                "--mean-ms must be a positive number of milliseconds, got {mean_ms}"
            ));
        }
        Ok(crate::bench::ClusterOptions {
            experiments,
            controller,
            population,
            generations,
            workers,
            threads,
            mean: std::time::Duration::from_secs_f64(mean_ms / 1e3),
            slow_every,
            slow_factor,
            max_running: max_running.map(|m| m as usize),
            lengths_from,
            scratch,
            keep,
        })
    }
}
