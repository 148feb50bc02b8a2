//! `modbots replay RUN [--generation G] [--best | --individual I] [--trace FILE.csv]
//! [--gltf FILE.glb] [--svg FILE.svg]`:
//! re-simulates a stored genome with the run's stored settings and checks that the result is
//! the stored one bit for bit. A result that does not reproduce is an error that says what
//! differs: it means the store, the build or the machine cannot be trusted for this run.

use crate::run::STORE_FILE;
use crate::store::{IndividualRow, Store};
use anyhow::{Context, bail};
use clap::Args;
use modbots_common::Genome;
use modbots_worker::episode::{Probes, Status, evaluate_with};
use modbots_worker::model::engine_fingerprint;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub(crate) struct ReplayArgs {
    /// The run directory.
    run: PathBuf,
    /// The generation (default: the last committed one).
    #[arg(long)]
    generation: Option<u64>,
    /// The best-so-far individual at that generation (the default).
    #[arg(long, conflicts_with = "individual")]
    best: bool,
    /// This individual of the generation instead (its index in the population).
    #[arg(long)]
    individual: Option<usize>,
    /// Write the episode's trace (the `modbots-worker eval --trace` format) here.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Write the episode as an animated glTF 2.0 binary (every collider box, the floor, every
    /// physics step) here.
    #[arg(long)]
    gltf: Option<PathBuf>,
    /// Write a diagram of the body tree (drawn without simulation; pruned modules marked) here.
    #[arg(long)]
    svg: Option<PathBuf>,
}

/// Which stored individual to replay, as (generation, index).
fn choose(store: &Store, args: &ReplayArgs) -> anyhow::Result<(u64, usize)> {
    let last = store
        .last_generation()?
        .context("the run has no committed generation")?;
    let generation = args.generation.unwrap_or(last);
    if generation > last {
        bail!("the run has generations 0 to {last}; there is no generation {generation}");
    }
    match args.individual {
        Some(i) => Ok((generation, i)),
        None => store
            .generation(generation)?
            .and_then(|g| g.best_so_far_at)
            .with_context(|| {
                format!("no individual up to generation {generation} has a fitness; name one with --individual")
            }),
    }
}

pub(crate) fn main(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let path = args.run.join(STORE_FILE);
    if !path.exists() {
        eprintln!(
            "modbots: {} holds no run ({STORE_FILE} is missing)",
            args.run.display()
        );
        return Ok(ExitCode::from(super::EXIT_INVALID));
    }
    let store = Store::open_read_only(&path)?;
    store.check_schema()?;
    let engine = store.meta("engine")?.unwrap_or_default();
    if engine != engine_fingerprint() {
        bail!(
            "this run was made with engine `{engine}`, this build is `{}`: its results cannot be reproduced here (use the build that made the run)",
            engine_fingerprint()
        );
    }
    let config = store.config()?;
    let (generation, index) = match choose(&store, &args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("modbots: {e:#}");
            return Ok(ExitCode::from(super::EXIT_INVALID));
        }
    };
    let rows = store.individuals(generation)?;
    let Some(stored) = rows.get(index) else {
        eprintln!(
            "modbots: generation {generation} has individuals 0 to {}; there is no individual {index}",
            rows.len().saturating_sub(1)
        );
        return Ok(ExitCode::from(super::EXIT_INVALID));
    };
    let genome = Genome::from_json(&stored.genome)
        .map_err(|e| anyhow::anyhow!("stored genome {generation}/{index}: {e}"))?;

    let mut trace = Vec::new();
    let mut motion = modbots_worker::motion::Motion::default();
    let replayed = evaluate_with(
        &genome,
        &config.eval,
        Probes {
            trace: args.trace.is_some().then_some(&mut trace),
            motion: args.gltf.is_some().then_some(&mut motion),
            ..Probes::default()
        },
    );
    if let Some(path) = &args.trace {
        modbots_worker::trace::write_csv(path, &trace).map_err(anyhow::Error::msg)?;
    }
    if let Some(path) = &args.svg {
        let shape = genome.shape();
        let expressed =
            modbots_worker::prune::expressed(&modbots_worker::layout::Layout::new(&shape));
        let title = format!(
            "{} generation {generation}, individual {index}: {} of {} modules expressed, fitness {}",
            args.run.display(),
            expressed.iter().filter(|&&e| e).count(),
            shape.len(),
            stored.fitness.map_or("none".into(), |f| format!("{f:.4}"))
        );
        std::fs::write(path, crate::svg::body_diagram(&shape, &expressed, &title))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = &args.gltf {
        std::fs::write(path, crate::gltf::glb(&motion))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }

    let (status, reason) = match &replayed.status {
        Status::Ok => ("ok", None),
        Status::Failed { reason } => ("failed", Some(reason.clone())),
    };
    let expressed = serde_json::to_string(&replayed.expressed).expect("indices serialize");
    let differences = differences(stored, status, &replayed, &expressed);
    let report = serde_json::json!({
        "generation": generation,
        "individual": index,
        "status": status,
        "stored_fitness": stored.fitness,
        "replayed_fitness": replayed.fitness,
        "expressed_modules": replayed.expressed.len(),
        "early_stopped": replayed.early_stopped,
        "stop_time": replayed.stop_time,
        "error": reason,
        "identical": differences.is_empty(),
    });
    println!("{report}");
    if !differences.is_empty() {
        bail!(
            "individual {index} of generation {generation} does not reproduce: {}",
            differences.join("; ")
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// What differs between the stored and the replayed result (empty: identical, bit for bit).
fn differences(
    stored: &IndividualRow,
    status: &str,
    replayed: &modbots_worker::episode::Evaluation,
    expressed: &str,
) -> Vec<String> {
    let mut out = Vec::new();
    if stored.status != status {
        out.push(format!("status {} stored, {status} now", stored.status));
    }
    if stored.fitness.map(f64::to_bits) != replayed.fitness.map(f64::to_bits) {
        out.push(format!(
            "fitness {:?} stored, {:?} now",
            stored.fitness, replayed.fitness
        ));
    }
    if stored.expressed != expressed {
        out.push(format!(
            "expressed modules {} stored, {expressed} now",
            stored.expressed
        ));
    }
    if stored.early_stopped != replayed.early_stopped
        || stored.stop_time.to_bits() != replayed.stop_time.to_bits()
    {
        out.push(format!(
            "stop at {} s (early {}) stored, {} s (early {}) now",
            stored.stop_time, stored.early_stopped, replayed.stop_time, replayed.early_stopped
        ));
    }
    out
}
