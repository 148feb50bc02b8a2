//! A run: the GA loop over a run store, with exact resume and the fitness cache.
//!
//! A run is a pure function of its [`ExperimentConfig`] (and the model version): the same
//! genomes and fitnesses whatever evaluates them, the order evaluations finish in, the cache
//! setting, or how often it was interrupted and resumed. Resuming reads the last committed
//! generation from the store and continues with the named RNG streams, so no RNG state is saved.

mod cache;
pub mod ga;

use crate::scheduler::{Candidate, Evaluate};
use crate::stop::{Stop, Stopped};
use crate::store::{
    Best, EncodedGenome, GenerationRow, GenomeDigest, IndividualRow, NewIndividual, Outcome,
    RunStore, SCHEMA_VERSION, STORE_FILE, unix_now,
};
use anyhow::{Context, bail};
use cache::FitnessCache;
use modbots_common::experiment::ExperimentConfig;
use modbots_common::mutation::MutationLog;
use modbots_common::{Evaluation, Genome, ModelVersion, model};
use modbots_proto::WireGenome;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// The store.
    pub store: PathBuf,
    /// Generations committed in this invocation.
    pub generations_run: u64,
    /// The generation the run resumed after, if it resumed.
    pub resumed_after: Option<u64>,
    /// The best individual of the whole run.
    pub best: Option<Best>,
    /// The run had already finished: nothing was run or written.
    pub finished_before: bool,
}

/// Evaluates a generation's genomes, reusing cached results when enabled. Returns each
/// result and whether it came from the cache.
fn evaluate_generation(
    config: &ExperimentConfig,
    evaluator: &dyn Evaluate,
    stop: &Stop,
    cache: &mut FitnessCache,
    genomes: &[Candidate<'_>],
    digests: &[GenomeDigest],
) -> anyhow::Result<Vec<(Evaluation, bool)>> {
    let keys: Vec<[u8; 32]> = digests.iter().map(|d| cache.key(d)).collect();
    let mut out: Vec<Option<(Evaluation, bool)>> = vec![None; genomes.len()];
    let mut todo: Vec<usize> = Vec::new();
    let mut first_of: HashMap<[u8; 32], usize> = HashMap::new();
    for (i, k) in keys.iter().enumerate() {
        if config.reuse_fitness {
            if let Some(e) = cache.get(k) {
                out[i] = Some((e.clone(), true));
                continue;
            }
            // A duplicate within the generation is evaluated once.
            if first_of.contains_key(k) {
                continue;
            }
            first_of.insert(*k, i);
        }
        todo.push(i);
    }
    let batch: Vec<Candidate<'_>> = todo.iter().map(|&i| genomes[i]).collect();
    let results = evaluator.evaluate(&batch, &config.eval, stop)?;
    for (&i, r) in todo.iter().zip(results) {
        if config.reuse_fitness {
            cache.insert(keys[i], r.clone());
        }
        out[i] = Some((r, false));
    }
    for (i, k) in keys.iter().enumerate() {
        if out[i].is_none() {
            let e = cache.get(k).expect("a duplicate's first is cached").clone();
            out[i] = Some((e, true));
        }
    }
    Ok(out
        .into_iter()
        .map(|o| o.expect("every genome has a result"))
        .collect())
}

/// Statistics of a generation, given the best so far before it.
fn stats(
    generation: u64,
    rows: &[NewIndividual<'_>],
    previous_best: Option<Best>,
    wall: f64,
) -> GenerationRow {
    let fitness: Vec<Option<f64>> = rows.iter().map(|r| r.evaluation.fitness).collect();
    // The generation's best replaces the best so far only if it strictly exceeds it.
    let mut best = previous_best;
    for r in rows {
        if let Some(f) = r.evaluation.fitness
            && best.is_none_or(|b| f > b.fitness)
        {
            best = Some(Best {
                fitness: f,
                generation,
                index: r.index,
            });
        }
    }
    let n = rows.len() as f64;
    GenerationRow {
        generation,
        fitness: ga::fitness_stats(&fitness),
        best_so_far: best,
        mean_genome_modules: rows
            .iter()
            .map(|r| r.evaluation.genome_modules as f64)
            .sum::<f64>()
            / n,
        mean_expressed_modules: rows
            .iter()
            .map(|r| r.evaluation.expressed.len() as f64)
            .sum::<f64>()
            / n,
        evaluations: rows.len(),
        cache_hits: rows.iter().filter(|r| r.cached).count(),
        failures: rows
            .iter()
            .filter(|r| r.evaluation.fitness.is_none())
            .count(),
        wall_seconds: wall,
    }
}

/// The lines in which two configurations differ, as "stored:/given:" pairs.
pub fn config_diff(stored: &ExperimentConfig, given: &ExperimentConfig) -> String {
    let (a, b) = (stored.to_toml(), given.to_toml());
    let (a, b): (Vec<&str>, Vec<&str>) = (a.lines().collect(), b.lines().collect());
    let mut out = Vec::new();
    for line in &a {
        if !b.contains(line) {
            out.push(format!("  stored: {line}"));
        }
    }
    for line in &b {
        if !a.contains(line) {
            out.push(format!("  given:  {line}"));
        }
    }
    out.join("\n")
}

/// Checks that a stored configuration can be continued with `config`: everything must be
/// equal except `generations`, which may grow (extending a finished run).
fn check_resumable(
    stored: &ExperimentConfig,
    config: &ExperimentConfig,
    last: u64,
) -> anyhow::Result<()> {
    let same_but_length = ExperimentConfig {
        generations: config.generations,
        ..stored.clone()
    };
    if &same_but_length != config {
        bail!(
            "this run directory holds a run with a different configuration; use another directory, or the stored configuration:\n{}",
            config_diff(stored, config)
        );
    }
    if config.generations < last {
        bail!(
            "the run already has {last} generations; --generations {} would shorten it",
            config.generations
        );
    }
    Ok(())
}

/// Refuses to continue a run made under another model version: its generations and this
/// build's would come from two models. (An older version's run can still be read, and
/// replayed under its own version: `replay_model`.)
fn check_model(store: &RunStore) -> anyhow::Result<()> {
    let stored = store.meta("engine")?.unwrap_or_default();
    let ours = ModelVersion::CURRENT;
    if !ours.accepts(&stored) {
        let older = ModelVersion::from_identity(&stored).is_some_and(|v| v < ours);
        bail!(
            "this run was made with {}, this build is {ours}: its results would differ, so it cannot be resumed here (use a build of the run's model version{})",
            model::describe(&stored),
            if older {
                "; this build can still report, export and replay it"
            } else {
                ""
            }
        );
    }
    Ok(())
}

/// Refuses a run of another model version before its store is first opened for writing (by
/// [`run`], and by `resume`'s `store::stored_run` before that), which would migrate an old
/// schema: a refused run leaves the file exactly as it was. A store that is missing or cannot
/// be read here is left to the writable open to report, and [`run`] checks the model again
/// once it holds the store.
pub(crate) fn refuse_other_model(path: &Path) -> anyhow::Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let Ok(store) = RunStore::open_read_only(path) else {
        return Ok(());
    };
    if store.last_generation()?.is_some() {
        check_model(&store)?;
    }
    Ok(())
}

/// The model to re-simulate a run made under `identity` (a store's `meta.engine`) with: that
/// model version's own, so that a replay gives the stored results bit for bit, if this build
/// simulates that version.
#[cfg(feature = "simulator")]
pub fn replay_model(identity: &str) -> anyhow::Result<modbots_worker::model::Variant> {
    ModelVersion::from_identity(identity)
        .and_then(modbots_worker::model::Variant::of_model)
        .with_context(|| {
            format!(
                "this run was made with {}, which this build ({}) does not simulate, so it cannot be reproduced here (use a build of the run's model version)",
                model::describe(identity),
                ModelVersion::CURRENT
            )
        })
}

/// Why `dir` cannot take a new run of `config`, if it cannot: it already holds this run
/// (finished or not; `resume` says how to continue it) or a different one (the differences
/// named; `choose` names the option that picks another directory).
pub fn refuse_new(
    dir: &Path,
    config: &ExperimentConfig,
    resume: &str,
    choose: &str,
) -> anyhow::Result<Option<String>> {
    let Some(stored) = crate::store::stored_run(dir)? else {
        return Ok(None);
    };
    if stored.config == *config {
        let state = if stored.finished {
            "finished"
        } else {
            "unfinished"
        };
        return Ok(Some(format!(
            "{} already holds this run ({state}, {} generations committed); continue it with {resume}",
            dir.display(),
            stored.last_generation,
        )));
    }
    Ok(Some(format!(
        "{} already holds a different run; choose another {choose}. Differences:\n{}",
        dir.display(),
        config_diff(&stored.config, config)
    )))
}

/// [`run`], with the run listed in the run index beside `dir` (`index.sqlite`, see
/// [`crate::store::run_index`]): running when it starts, then finished, interrupted (with its
/// last committed generation) or failed, so that an analysis sees every run that was started.
pub fn run_registered(
    config: ExperimentConfig,
    dir: &Path,
    evaluator: &dyn Evaluate,
    stop: &Stop,
    progress: impl FnMut(&GenerationRow, &RunStore),
) -> anyhow::Result<RunSummary> {
    use crate::store::{RunEntry, run_index};
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the run directory {}", dir.display()))?;
    let registered = config.clone();
    let index = |outcome, last_generation, best: Option<Best>| {
        run_index::record(
            dir,
            &RunEntry {
                config: &registered,
                outcome,
                last_generation,
                best_fitness: best.map(|b| b.fitness),
            },
        )
    };
    index(Outcome::Running, None, None)?;
    match run(config, dir, evaluator, stop, progress) {
        Ok(summary) => {
            index(
                Outcome::Finished,
                Some(registered.generations),
                summary.best,
            )?;
            Ok(summary)
        }
        Err(e) if e.is::<Stopped>() => {
            let committed = crate::store::stored_run(dir)
                .ok()
                .flatten()
                .map(|r| r.last_generation);
            let _ = index(Outcome::Interrupted, committed, None);
            Err(e)
        }
        Err(e) => {
            let _ = index(Outcome::Failed(format!("{e:#}")), None, None);
            Err(e)
        }
    }
}

/// Runs (or resumes) the experiment in `dir` with `evaluator`, until it finishes or `stop` is
/// requested. `progress` is called after each committed generation, with the open store: the
/// run holds it exclusively, so this is where others may read it (the service answers reads of
/// a running experiment there). The evaluator is borrowed so that a sweep keeps one worker pool
/// for all its runs.
pub fn run(
    config: ExperimentConfig,
    dir: &Path,
    evaluator: &dyn Evaluate,
    stop: &Stop,
    mut progress: impl FnMut(&GenerationRow, &RunStore),
) -> anyhow::Result<RunSummary> {
    config.check().map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the run directory {}", dir.display()))?;
    let path = dir.join(STORE_FILE);
    // Before the writable open, which would migrate an old schema: a refused run (of
    // `modbots serve`, say) leaves its file exactly as it was.
    refuse_other_model(&path)?;
    let mut store = RunStore::open(&path)?;
    let identity = ModelVersion::CURRENT.identity();
    let settings_json = serde_json::to_string(&config.eval).expect("settings serialize");
    let mut cache = FitnessCache::new(identity.clone(), settings_json);

    let last = store.last_generation()?;
    let (mut genomes, mut fitness, mut best, start) = match last {
        None => {
            store.set_meta(&[
                ("schema_version", SCHEMA_VERSION.to_string()),
                ("config", config.to_toml()),
                ("engine", identity),
                ("code_version", env!("CARGO_PKG_VERSION").to_string()),
                ("host", hostname()),
                ("started_unix", unix_now().to_string()),
                ("outcome", Outcome::Running.text()),
            ])?;
            (Vec::new(), Vec::new(), None, 0)
        }
        Some(last) => {
            let refusal = store.config().and_then(|stored| {
                check_resumable(&stored, &config, last)?;
                check_model(&store)
            });
            if let Err(e) = refusal {
                // Left as it was found: closed, so readers can open it alone.
                let _ = store.close();
                return Err(e);
            }
            if last == config.generations
                && store.meta("outcome")?.as_deref() == Some(Outcome::Finished.text().as_str())
            {
                // Nothing to do, and nothing is rewritten.
                let best = store.generation(last)?.and_then(|g| g.best_so_far);
                store.close()?;
                return Ok(RunSummary {
                    store: path,
                    generations_run: 0,
                    resumed_after: None,
                    best,
                    finished_before: true,
                });
            }
            let rows = store.individuals(last)?;
            if rows.len() != config.population {
                bail!(
                    "the store's generation {last} has {} individuals, the configuration {}",
                    rows.len(),
                    config.population
                );
            }
            let genomes = rows
                .iter()
                .map(|r| {
                    Genome::from_json(&r.genome).map_err(|e| {
                        anyhow::anyhow!("stored genome {}/{}: {e}", r.generation, r.index)
                    })
                })
                .collect::<anyhow::Result<Vec<_>>>()?;
            let fitness = rows.iter().map(IndividualRow::fitness).collect();
            let stats = store.generation(last)?.context("missing statistics")?;
            if config.reuse_fitness {
                for (digest, evaluation) in store.evaluated_digests()? {
                    cache.insert(cache.key(&digest), evaluation);
                }
            }
            store.set_meta(&[
                ("config", config.to_toml()),
                ("outcome", Outcome::Running.text()),
                ("resumed_unix", unix_now().to_string()),
            ])?;
            (genomes, fitness, stats.best_so_far, last + 1)
        }
    };

    let mut generations_run = 0;
    for generation in start..=config.generations {
        let started = Instant::now();
        let (children, parents, logs): (Vec<Genome>, Vec<Option<usize>>, Vec<Option<MutationLog>>) =
            if generation == 0 {
                let g = ga::initial_population(&config);
                let n = g.len();
                (g, vec![None; n], vec![None; n])
            } else {
                let mut c = Vec::new();
                let mut p = Vec::new();
                let mut l = Vec::new();
                for (parent, child, log) in ga::offspring(&config, generation, &genomes, &fitness) {
                    c.push(child);
                    p.push(Some(parent));
                    l.push(Some(log));
                }
                (c, p, l)
            };
        // Encoded once: workers get these bytes, the store keeps them, and the fitness cache
        // keys on their digest.
        let wires: Vec<WireGenome> = children.iter().map(WireGenome::of).collect();
        let encoded: Vec<EncodedGenome> = wires.iter().map(EncodedGenome::wire).collect();
        let digests: Vec<GenomeDigest> = encoded.iter().map(EncodedGenome::digest).collect();
        let candidates = Candidate::pairs(&children, &wires);
        let results = match evaluate_generation(
            &config,
            evaluator,
            stop,
            &mut cache,
            &candidates,
            &digests,
        ) {
            Ok(r) => r,
            Err(e) if e.is::<Stopped>() => {
                // Asked to stop: the generation in progress is recomputed identically on
                // resume.
                let _ = store.set_outcome(&Outcome::Interrupted);
                let _ = store.close();
                return Err(e.context(format!(
                    "generation {generation} was not committed; `modbots resume` continues the run"
                )));
            }
            Err(e) => {
                // Committed generations stay; the run can be resumed once workers are back.
                let _ = store.set_outcome(&Outcome::Failed(format!("{e:#}")));
                let _ = store.close();
                return Err(e.context(format!("generation {generation} could not be evaluated; `modbots resume` continues the run")));
            }
        };
        let logs: Vec<Option<String>> = logs
            .iter()
            .map(|l| {
                l.as_ref()
                    .map(|l| serde_json::to_string(l).expect("logs serialize"))
            })
            .collect();
        let individuals: Vec<NewIndividual<'_>> = results
            .iter()
            .zip(&encoded)
            .enumerate()
            .map(|(i, ((evaluation, cached), genome))| NewIndividual {
                generation,
                index: i,
                genome,
                evaluation,
                parent: parents[i],
                mutations: logs[i].as_deref(),
                cached: *cached,
            })
            .collect();
        let stats_row = stats(
            generation,
            &individuals,
            best,
            started.elapsed().as_secs_f64(),
        );
        if let Err(e) = store.commit(&stats_row, &individuals) {
            let _ = store.set_outcome(&Outcome::Failed(format!("{e:#}")));
            return Err(e);
        }
        progress(&stats_row, &store);
        best = stats_row.best_so_far;
        fitness = results.iter().map(|(e, _)| e.fitness).collect();
        genomes = children;
        generations_run += 1;
    }
    store.set_meta(&[
        ("ended_unix", unix_now().to_string()),
        ("outcome", Outcome::Finished.text()),
    ])?;
    store.close()?;
    Ok(RunSummary {
        store: path,
        generations_run,
        resumed_after: last,
        best,
        finished_before: false,
    })
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}
