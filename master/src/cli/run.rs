//! `modbots run` and `modbots resume`: the GA on local worker processes, remote gRPC workers
//! or in-process threads, stored in SQLite.

use super::{Context, EXIT_INVALID, EXIT_STOPPED};
use crate::run::{refuse_new, run_registered};
use crate::scheduler::{Evaluate, WorkerPool};
use crate::stop::Stopped;
use crate::store::{Best, STORE_FILE, stored_run};
use anyhow::Context as _;
use clap::Args;
use modbots_common::ControllerKind;
use modbots_common::experiment::{ExperimentConfig, Overrides};
use modbots_common::logging::RECORD;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

/// Where evaluations run.
#[derive(Debug, Args)]
pub(crate) struct EvaluatorArgs {
    /// Local worker processes (children of this command, on loopback ports; default 2).
    #[arg(long, conflicts_with_all = ["workers", "threads"])]
    local_workers: Option<usize>,
    /// Threads per local worker process.
    #[arg(long, default_value_t = 1)]
    worker_threads: usize,
    /// Remote gRPC workers instead (host:port,host:port,...).
    #[arg(long, value_delimiter = ',', conflicts_with = "threads")]
    workers: Vec<String>,
    /// In-process threads instead of worker processes.
    #[arg(long)]
    threads: Option<usize>,
    /// Seconds a worker may take for one evaluation before its job is re-dispatched.
    #[arg(long, default_value_t = 300)]
    job_timeout: u64,
    /// File holding the workers' token (else `MODBOTS_TOKEN`), presented on every call. Local
    /// worker processes are given it too.
    #[arg(long)]
    token_file: Option<PathBuf>,
}

/// What experiment to run: a config file and the overrides `run` and `sweep` share.
#[derive(Debug, Args)]
pub(crate) struct ExperimentArgs {
    /// Experiment TOML (omitted fields take the paper's values).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Controller (default: the config file's, else sine).
    #[arg(long)]
    controller: Option<ControllerKind>,
    /// Seed (overrides the file).
    #[arg(long)]
    seed: Option<u64>,
    /// Offspring generations (overrides the file).
    #[arg(long)]
    pub(crate) generations: Option<u64>,
    /// Population (overrides the file).
    #[arg(long)]
    population: Option<usize>,
}

impl ExperimentArgs {
    /// The resolved, checked configuration; the inner error names what is wrong.
    pub(crate) fn resolve(&self) -> anyhow::Result<Result<ExperimentConfig, String>> {
        let config = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                match ExperimentConfig::from_toml_with_controller(&text, self.controller) {
                    Ok(c) => c,
                    Err(e) => return Ok(Err(format!("{}: {e}", path.display()))),
                }
            }
            None => ExperimentConfig::paper(self.controller.unwrap_or(ControllerKind::Sine), 1),
        };
        Ok(config.with_overrides(Overrides {
            seed: self.seed,
            generations: self.generations,
            population: self.population,
        }))
    }
}

#[derive(Debug, Args)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    experiment: ExperimentArgs,
    /// Run directory (default: runs/<controller>-seed<seed>). It must not hold another run.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    evaluators: EvaluatorArgs,
}

#[derive(Debug, Args)]
pub(crate) struct ResumeArgs {
    /// The run directory.
    run: PathBuf,
    /// Extend the run to this many generations.
    #[arg(long)]
    generations: Option<u64>,
    #[command(flatten)]
    evaluators: EvaluatorArgs,
}

pub(crate) fn invalid(message: impl std::fmt::Display) -> anyhow::Result<ExitCode> {
    eprintln!("modbots: {message}");
    Ok(ExitCode::from(EXIT_INVALID))
}

pub(crate) fn run_main(args: RunArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    let config = match args.experiment.resolve()? {
        Ok(c) => c,
        Err(why) => return invalid(why),
    };
    let dir = args.out.unwrap_or_else(|| {
        PathBuf::from(format!("runs/{}-seed{}", config.controller, config.seed))
    });
    let resume = format!("`modbots resume {}`", dir.display());
    if let Some(why) = refuse_new(&dir, &config, &resume, "--out")? {
        return invalid(why);
    }
    execute(config, &dir, &args.evaluators, cx)
}

pub(crate) fn resume_main(args: ResumeArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    // Before the store is opened for writing, which would migrate an old schema.
    if let Err(e) = crate::run::refuse_other_model(&args.run.join(STORE_FILE)) {
        return invalid(format!("{}: {e:#}", args.run.display()));
    }
    let Some(stored) = stored_run(&args.run)? else {
        return invalid(format!(
            "{} holds no run to resume (no committed generation in {})",
            args.run.display(),
            STORE_FILE
        ));
    };
    let mut config = stored.config.clone();
    if let Some(g) = args.generations {
        config.generations = g;
    }
    if stored.finished && config.generations == stored.config.generations {
        eprintln!(
            "modbots: {} has already finished all {} generations; nothing to do (--generations N extends it)",
            args.run.display(),
            config.generations
        );
        return Ok(ExitCode::SUCCESS);
    }
    execute(config, &args.run, &args.evaluators, cx)
}

fn execute(
    config: ExperimentConfig,
    dir: &Path,
    e: &EvaluatorArgs,
    cx: &Context,
) -> anyhow::Result<ExitCode> {
    let pool = match Pool::start(e, cx)? {
        Ok(p) => p,
        Err(why) => return invalid(why),
    };
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    start_log(cx, &dir.join("run.log"))?;
    run_one(config, dir, &pool, cx)
}

/// The evaluators of one command, started once: a sweep runs all its cells on the same pool.
pub(crate) struct Pool {
    evaluator: Box<dyn Evaluate>,
}

impl Pool {
    /// Starts (or connects to) the evaluators `e` names. The inner error is a mistake of the
    /// user's (a bad token file, unreachable workers, no simulator in this build), reported
    /// without a backtrace.
    pub(crate) fn start(e: &EvaluatorArgs, cx: &Context) -> anyhow::Result<Result<Pool, String>> {
        let token = match modbots_proto::auth::Token::load(e.token_file.as_deref()) {
            Ok(t) => t,
            Err(why) => return Ok(Err(why)),
        };
        let timeout = Duration::from_secs(e.job_timeout.max(1));
        let evaluator: Box<dyn Evaluate> = if !e.workers.is_empty() {
            match cx
                .runtime
                .block_on(WorkerPool::connect(&e.workers, timeout, token.as_ref()))
            {
                Ok(p) => Box::new(p),
                Err(err) => return Ok(Err(format!("{err:#}"))),
            }
        } else {
            match local_evaluator(e, token.as_ref(), timeout, cx)? {
                Ok(l) => l,
                Err(why) => return Ok(Err(why)),
            }
        };
        Ok(Ok(Pool { evaluator }))
    }
}

/// In-process threads (`--threads`) or local worker processes (the default).
#[cfg(feature = "simulator")]
fn local_evaluator(
    e: &EvaluatorArgs,
    token: Option<&modbots_proto::auth::Token>,
    timeout: Duration,
    cx: &Context,
) -> anyhow::Result<Result<Box<dyn Evaluate>, String>> {
    use crate::scheduler::{LocalProcesses, Threads};
    if let Some(threads) = e.threads {
        return Ok(Ok(Box::new(Threads::new(threads))));
    }
    let count = e.local_workers.unwrap_or(2).max(1);
    let local = cx.runtime.block_on(LocalProcesses::start(
        count,
        e.worker_threads.max(1),
        token,
        timeout,
    ))?;
    Ok(Ok(Box::new(local)))
}

#[cfg(not(feature = "simulator"))]
fn local_evaluator(
    e: &EvaluatorArgs,
    _: Option<&modbots_proto::auth::Token>,
    _: Duration,
    _: &Context,
) -> anyhow::Result<Result<Box<dyn Evaluate>, String>> {
    let what = if e.threads.is_some() {
        "--threads (in-process evaluation)"
    } else {
        "running without --workers (local worker processes)"
    };
    Ok(Err(format!(
        "{}; evaluate on remote workers with --workers HOST:PORT,...",
        super::needs_simulator(what)
    )))
}

/// Runs or resumes one experiment on `pool`, reporting progress on stderr and the outcome in the
/// run register. Exits with [`EXIT_STOPPED`] when a signal stopped it.
pub(crate) fn run_one(
    config: ExperimentConfig,
    dir: &Path,
    pool: &Pool,
    cx: &Context,
) -> anyhow::Result<ExitCode> {
    let where_ = &pool.evaluator.describe();
    eprintln!(
        "modbots: {} seed {}, population {}, {} generations, {where_}, store {}",
        config.controller,
        config.seed,
        config.population,
        config.generations,
        dir.join(STORE_FILE).display()
    );
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    tracing::info!(target: RECORD, controller = %config.controller, seed = config.seed, population = config.population,
        generations = config.generations, evaluators = %where_, "run started");
    let total = config.generations;
    // A progress bar on a terminal; one line per generation otherwise (logs, pipes, tests).
    use std::io::IsTerminal;
    let bar = std::io::stderr().is_terminal().then(|| {
        let bar = indicatif::ProgressBar::new(total + 1);
        bar.set_style(
            indicatif::ProgressStyle::with_template("gen {pos}/{len} {wide_bar} {msg}")
                .expect("progress template"),
        );
        bar
    });
    let result = run_registered(config, dir, &*pool.evaluator, &cx.stop, |g, _| {
        let max = g.fitness.map(|f| f.max);
        let mean = g.fitness.map(|f| f.mean);
        let best_so_far = g.best_so_far.map(|b| b.fitness);
        tracing::info!(target: RECORD, generation = g.generation, max = ?max, mean = ?mean, best_so_far = ?best_so_far,
            cache_hits = g.cache_hits, failures = g.failures, wall_seconds = g.wall_seconds, "generation committed");
        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        let simulated = g.evaluations - g.cache_hits;
        let rate = simulated as f64 / g.wall_seconds.max(1e-9);
        let line = format!(
            "gen {:>4}/{total}  best {}  mean {}  best-so-far {}  modules {:.1} (expressed {:.1})  cached {}  failed {}  {:.1}s  {rate:.1} eval/s",
            g.generation,
            fmt(max),
            fmt(mean),
            fmt(best_so_far),
            g.mean_genome_modules,
            g.mean_expressed_modules,
            g.cache_hits,
            g.failures,
            g.wall_seconds
        );
        match &bar {
            Some(bar) => {
                bar.set_position(g.generation + 1);
                bar.set_message(format!(
                    "best {}  mean {}  best-so-far {}  {rate:.1} eval/s  failed {}",
                    fmt(max),
                    fmt(mean),
                    fmt(best_so_far),
                    g.failures
                ));
            }
            None => eprintln!("{line}"),
        }
    });
    if let Some(bar) = &bar {
        bar.finish();
    }
    let summary = match result {
        Ok(s) => s,
        Err(e) if e.is::<Stopped>() => {
            tracing::warn!(target: RECORD, "run stopped: {e:#}");
            let committed = stored_run(dir).ok().flatten().map(|r| r.last_generation);
            eprintln!(
                "modbots: stopped; generations up to {} are committed; `modbots resume {}` continues the run",
                committed.map_or("none".into(), |g| g.to_string()),
                dir.display()
            );
            return Ok(ExitCode::from(EXIT_STOPPED));
        }
        Err(e) => {
            tracing::error!(target: RECORD, "run failed: {e:#}");
            return Err(e);
        }
    };
    tracing::info!(target: RECORD, best = ?summary.best, "run finished");
    if let Some(g) = summary.resumed_after {
        eprintln!("modbots: resumed after generation {g}");
    }
    match summary.best {
        Some(Best {
            fitness,
            generation,
            index,
        }) => println!(
            "best fitness {fitness} (generation {generation}, individual {index}); store {}",
            summary.store.display()
        ),
        None => println!(
            "no individual has a fitness; store {}",
            summary.store.display()
        ),
    }
    Ok(ExitCode::SUCCESS)
}

/// Sends the log (progress, worker faults, from every thread) to the log file `path` as well
/// as stderr (a run's `run.log`, a sweep's `sweep.log`, the service's `serve.log`).
pub(crate) fn start_log(cx: &Context, path: &Path) -> anyhow::Result<()> {
    cx.log
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))
}
