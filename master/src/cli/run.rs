//! `modbots run`: runs or resumes an experiment on local threads or gRPC workers, stored in
//! SQLite.

use crate::local::LocalEvaluator;
use crate::remote::RemotePool;
use crate::run::{Evaluators, STORE_FILE, run};
use anyhow::Context;
use clap::Args;
use modbots_common::ControllerKind;
use modbots_common::experiment::ExperimentConfig;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub(crate) struct RunArgs {
    /// Experiment TOML (omitted fields take the paper's values). Without it, the paper's
    /// experiment for --controller.
    config: Option<PathBuf>,
    /// Controller (without a config file; default sine).
    #[arg(long)]
    controller: Option<ControllerKind>,
    /// Seed (overrides the file).
    #[arg(long)]
    seed: Option<u64>,
    /// Offspring generations (overrides the file; a finished run can be extended).
    #[arg(long)]
    generations: Option<u64>,
    /// Population (overrides the file).
    #[arg(long)]
    population: Option<usize>,
    /// Local evaluation threads (default: the machine's cores).
    #[arg(long, conflicts_with = "workers")]
    threads: Option<usize>,
    /// Evaluate on these gRPC workers instead (host:port,host:port,...).
    #[arg(long, value_delimiter = ',')]
    workers: Vec<String>,
    /// Seconds a worker may take for one evaluation before its job is re-dispatched.
    #[arg(long, default_value_t = 300)]
    job_timeout: u64,
    /// Run directory (default runs/<controller>-seed<seed>). An existing run there is resumed.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub(crate) fn main(args: RunArgs) -> anyhow::Result<ExitCode> {
    let mut config = match &args.config {
        Some(path) => {
            if args.controller.is_some() {
                eprintln!(
                    "modbots: give the controller in the config file or with --controller, not both"
                );
                return Ok(ExitCode::from(super::EXIT_INVALID));
            }
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            match ExperimentConfig::from_toml(&text) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("modbots: {}: {e}", path.display());
                    return Ok(ExitCode::from(super::EXIT_INVALID));
                }
            }
        }
        None => ExperimentConfig::paper(args.controller.unwrap_or(ControllerKind::Sine), 1),
    };
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(g) = args.generations {
        config.generations = g;
    }
    if let Some(p) = args.population {
        config.population = p;
    }
    if let Err(e) = config.check() {
        eprintln!("modbots: {e}");
        return Ok(ExitCode::from(super::EXIT_INVALID));
    }
    let (evaluators, where_) = if args.workers.is_empty() {
        let threads = args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        (
            Evaluators::Local(LocalEvaluator::new(threads)),
            format!("{threads} local threads"),
        )
    } else {
        let pool = RemotePool::connect(
            &args.workers,
            std::time::Duration::from_secs(args.job_timeout.max(1)),
        )?;
        let description = format!(
            "{} workers ({} threads)",
            args.workers.len(),
            pool.threads()
        );
        (Evaluators::Remote(pool), description)
    };
    let dir = args.out.unwrap_or_else(|| {
        PathBuf::from(format!("runs/{}-seed{}", config.controller, config.seed))
    });
    eprintln!(
        "modbots: {} seed {}, population {}, {} generations, {where_}, store {}",
        config.controller,
        config.seed,
        config.population,
        config.generations,
        dir.join(STORE_FILE).display()
    );
    let total = config.generations;
    let summary = run(config, &dir, evaluators, |g| {
        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        eprintln!(
            "gen {:>4}/{total}  best {}  mean {}  best-so-far {}  modules {:.1} (expressed {:.1})  cached {}  failed {}  {:.1}s",
            g.generation,
            fmt(g.max),
            fmt(g.mean),
            fmt(g.best_so_far),
            g.mean_genome_modules,
            g.mean_expressed_modules,
            g.cache_hits,
            g.failures,
            g.wall_seconds
        );
    })?;
    if summary.finished_before {
        eprintln!(
            "modbots: this run has already finished all {total} generations; nothing to do (use --generations to extend it)"
        );
    } else if let Some(g) = summary.resumed_after {
        eprintln!("modbots: resumed after generation {g}");
    }
    match summary.best {
        Some((f, g, i)) => println!(
            "best fitness {f} (generation {g}, individual {i}); store {}",
            summary.store.display()
        ),
        None => println!(
            "no individual has a fitness; store {}",
            summary.store.display()
        ),
    }
    Ok(ExitCode::SUCCESS)
}
