//! `modbots replay RUN [--generation G] [--best | --individual I] [--trace FILE.csv]
//! [--gltf FILE.glb] [--svg FILE.svg] [--mjcf OUT.xml] [--urdf OUT.urdf]`:
//! re-simulates a stored genome with the run's stored settings, under the model version the run
//! was made with, and checks that the result is the stored one bit for bit. A result that does
//! not reproduce is an error that says what differs: it means the store, the build or the
//! machine cannot be trusted for this run.

#[cfg(feature = "simulator")]
use crate::run::replay_model;
#[cfg(feature = "simulator")]
use crate::store::{RunStore, STORE_FILE};
#[cfg(feature = "simulator")]
use anyhow::{Context, bail};
use clap::Args;
#[cfg(feature = "simulator")]
use modbots_common::Genome;
#[cfg(feature = "simulator")]
use modbots_worker::episode::{Probes, evaluate_with};
#[cfg(feature = "simulator")]
use serde::Serialize;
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
    /// Write the expressed body as MJCF, for MuJoCo, here (docs/export.md).
    #[arg(long, value_name = "OUT.xml")]
    mjcf: Option<PathBuf>,
    /// Write the expressed body as URDF, for ROS and Isaac, here (docs/export.md).
    #[arg(long, value_name = "OUT.urdf")]
    urdf: Option<PathBuf>,
    /// Write a diagram of the body tree (drawn without simulation; pruned modules marked) here.
    #[arg(long)]
    svg: Option<PathBuf>,
}

/// Without the simulator nothing can be re-simulated; `replay` says so.
#[cfg(not(feature = "simulator"))]
pub(crate) fn main(_: ReplayArgs) -> anyhow::Result<ExitCode> {
    super::run::invalid(super::needs_simulator("replay"))
}

/// Which stored individual to replay, as (generation, index).
#[cfg(feature = "simulator")]
fn choose(store: &RunStore, args: &ReplayArgs) -> anyhow::Result<(u64, usize)> {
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
            .and_then(|g| g.best_so_far)
            .map(|b| (b.generation, b.index))
            .with_context(|| {
                format!("no individual up to generation {generation} has a fitness; name one with --individual")
            }),
    }
}

#[cfg(feature = "simulator")]
pub(crate) fn main(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let path = args.run.join(STORE_FILE);
    if !path.exists() {
        eprintln!(
            "modbots: {} holds no run ({STORE_FILE} is missing)",
            args.run.display()
        );
        return Ok(ExitCode::from(super::EXIT_INVALID));
    }
    let store = RunStore::open_read_only(&path)?;
    let variant = replay_model(&store.meta("engine")?.unwrap_or_default())?;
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
            variant,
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
            stored
                .fitness()
                .map_or("none".into(), |f| format!("{f:.4}"))
        );
        std::fs::write(path, crate::viz::body_diagram(&shape, &expressed, &title))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    super::genome::write_body_files(
        &genome,
        &config.eval,
        args.mjcf.as_deref(),
        args.urdf.as_deref(),
    )?;
    if let Some(path) = &args.gltf {
        std::fs::write(path, crate::viz::glb(&motion))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }

    let differences = stored.evaluation.differences(&replayed);
    let report = ReplayReport {
        early_stopped: replayed.early_stopped,
        error: replayed.status.reason(),
        expressed_modules: replayed.expressed.len(),
        generation,
        identical: differences.is_empty(),
        individual: index,
        replayed_fitness: replayed.fitness,
        status: replayed.status.name(),
        stop_time: replayed.stop_time,
        stored_fitness: stored.fitness(),
    };
    println!("{}", serde_json::to_string(&report)?);
    if !differences.is_empty() {
        bail!(
            "individual {index} of generation {generation} does not reproduce: {}",
            differences.join("; ")
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// What `replay` prints (fields in alphabetical order, the order this output has always had).
#[cfg(feature = "simulator")]
#[derive(Serialize)]
struct ReplayReport<'a> {
    early_stopped: bool,
    error: Option<&'a str>,
    expressed_modules: usize,
    generation: u64,
    identical: bool,
    individual: usize,
    replayed_fitness: Option<f64>,
    status: &'static str,
    stop_time: f64,
    stored_fitness: Option<f64>,
}
