//! A run: the GA loop over a store, with exact resume and the fitness cache.
//!
//! A run is a pure function of its [`ExperimentConfig`] (and the code): the same genomes and
//! fitnesses whatever the number of threads, the order evaluations finish in, the cache setting,
//! or how often it was interrupted and resumed. Resuming reads the last committed generation
//! from the store and continues with the named RNG streams, so no RNG state is saved.

use crate::ga;
use crate::local::LocalEvaluator;
use crate::remote::RemotePool;
use crate::stop::Stopped;
use crate::store::{GenerationRow, IndividualRow, SCHEMA_VERSION, Store};
use anyhow::{Context, bail};
use modbots_common::Genome;
use modbots_common::experiment::ExperimentConfig;
use modbots_common::mutation::MutationLog;
use modbots_worker::episode::{Evaluation, Status};
use modbots_worker::model::engine_fingerprint;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The store's file name inside a run directory.
pub const STORE_FILE: &str = "run.sqlite";

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// The store.
    pub store: PathBuf,
    /// Generations committed in this invocation.
    pub generations_run: u64,
    /// The generation the run resumed after, if it resumed.
    pub resumed_after: Option<u64>,
    /// Best fitness over the whole run, and where.
    pub best: Option<(f64, u64, usize)>,
    /// The run had already finished: nothing was run or written.
    pub finished_before: bool,
}

/// The fitness-cache key of a genome: a hash of exactly what an evaluation depends on.
fn cache_key(engine: &str, settings_json: &str, genome_json: &str) -> [u8; 32] {
    let mut h = Sha256::new();
    for part in [engine, settings_json, genome_json] {
        h.update((part.len() as u64).to_le_bytes());
        h.update(part.as_bytes());
    }
    h.finalize().into()
}

/// An evaluation as the store keeps it.
fn row(
    generation: u64,
    index: usize,
    genome: String,
    e: &Evaluation,
    parent: Option<usize>,
    log: Option<&MutationLog>,
    cached: bool,
) -> IndividualRow {
    let (status, error) = match &e.status {
        Status::Ok => ("ok", None),
        Status::Failed { reason } => ("failed", Some(reason.clone())),
    };
    IndividualRow {
        generation,
        index,
        genome,
        status: status.into(),
        fitness: e.fitness,
        error,
        expressed: serde_json::to_string(&e.expressed).expect("indices serialize"),
        expressed_count: e.expressed.len(),
        genome_modules: e.genome_modules,
        parent,
        mutations: log.map(|l| serde_json::to_string(l).expect("logs serialize")),
        early_stopped: e.early_stopped,
        stop_time: e.stop_time,
        cached,
    }
}

/// Rebuilds an evaluation from its stored row (for the cache and for resuming).
fn evaluation_of(r: &IndividualRow) -> anyhow::Result<Evaluation> {
    Ok(Evaluation {
        status: match r.status.as_str() {
            "ok" => Status::Ok,
            _ => Status::Failed {
                reason: r.error.clone().unwrap_or_default(),
            },
        },
        fitness: r.fitness,
        expressed: serde_json::from_str(&r.expressed).context("stored expressed indices")?,
        genome_modules: r.genome_modules,
        early_stopped: r.early_stopped,
        stop_time: r.stop_time,
        sim_steps: 0,
    })
}

/// Where evaluations run: local threads, or remote workers over gRPC. Either way results come
/// back by position, so a run's results do not depend on the choice.
pub enum Evaluators {
    /// In-process threads.
    Local(LocalEvaluator),
    /// Remote workers.
    Remote(RemotePool),
    /// Remote workers shared with other experiments (`modbots serve`), and this experiment's
    /// own stop.
    Shared(std::sync::Arc<RemotePool>, crate::stop::Stop),
}

impl Evaluators {
    fn evaluate(
        &self,
        genomes: &[&Genome],
        settings: &modbots_common::EvalSettings,
    ) -> anyhow::Result<Vec<Evaluation>> {
        match self {
            Evaluators::Local(l) => Ok(l.evaluate(genomes, settings)?),
            Evaluators::Remote(r) => r.evaluate(genomes, settings),
            Evaluators::Shared(r, stop) => r.evaluate_until(genomes, settings, stop),
        }
    }
}

struct Runner<'e> {
    config: ExperimentConfig,
    evaluator: &'e Evaluators,
    engine: String,
    settings_json: String,
    cache: HashMap<[u8; 32], Evaluation>,
}

impl Runner<'_> {
    /// Evaluates a generation's genomes, reusing cached results when enabled. Returns each
    /// result and whether it came from the cache.
    fn evaluate(
        &mut self,
        genomes: &[Genome],
        json: &[String],
    ) -> anyhow::Result<Vec<(Evaluation, bool)>> {
        let keys: Vec<[u8; 32]> = json
            .iter()
            .map(|j| cache_key(&self.engine, &self.settings_json, j))
            .collect();
        let mut out: Vec<Option<(Evaluation, bool)>> = vec![None; genomes.len()];
        let mut todo: Vec<usize> = Vec::new();
        let mut first_of: HashMap<[u8; 32], usize> = HashMap::new();
        for (i, k) in keys.iter().enumerate() {
            if self.config.reuse_fitness {
                if let Some(e) = self.cache.get(k) {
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
        let batch: Vec<&Genome> = todo.iter().map(|&i| &genomes[i]).collect();
        let results = self.evaluator.evaluate(&batch, &self.config.eval)?;
        for (&i, r) in todo.iter().zip(results) {
            if self.config.reuse_fitness {
                self.cache.insert(keys[i], r.clone());
            }
            out[i] = Some((r, false));
        }
        for (i, k) in keys.iter().enumerate() {
            if out[i].is_none() {
                out[i] = Some((self.cache[k].clone(), true));
            }
        }
        Ok(out
            .into_iter()
            .map(|o| o.expect("every genome has a result"))
            .collect())
    }
}

/// Statistics of a generation, given the best so far before it.
fn stats(
    generation: u64,
    rows: &[IndividualRow],
    previous_best: Option<(f64, u64, usize)>,
    wall: f64,
) -> (GenerationRow, Option<(f64, u64, usize)>) {
    let fitness: Vec<Option<f64>> = rows.iter().map(|r| r.fitness).collect();
    let s = ga::fitness_stats(&fitness);
    // The generation's best replaces the best so far only if it strictly exceeds it.
    let mut best = previous_best;
    for r in rows {
        if let Some(f) = r.fitness
            && best.is_none_or(|(b, _, _)| f > b)
        {
            best = Some((f, generation, r.index));
        }
    }
    let n = rows.len() as f64;
    let row = GenerationRow {
        generation,
        max: s.map(|s| s.0),
        mean: s.map(|s| s.1),
        median: s.map(|s| s.2),
        min: s.map(|s| s.3),
        best_so_far: best.map(|b| b.0),
        best_so_far_at: best.map(|b| (b.1, b.2)),
        mean_genome_modules: rows.iter().map(|r| r.genome_modules as f64).sum::<f64>() / n,
        mean_expressed_modules: rows.iter().map(|r| r.expressed_count as f64).sum::<f64>() / n,
        evaluations: rows.len(),
        cache_hits: rows.iter().filter(|r| r.cached).count(),
        failures: rows.iter().filter(|r| r.fitness.is_none()).count(),
        wall_seconds: wall,
    };
    (row, best)
}

/// What a run directory holds.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredRun {
    /// Its configuration.
    pub config: ExperimentConfig,
    /// Its last committed generation.
    pub last_generation: u64,
    /// Whether it finished.
    pub finished: bool,
}

/// The run stored in `dir`, if any (None for a missing or empty store).
pub fn stored_run(dir: &Path) -> anyhow::Result<Option<StoredRun>> {
    let path = dir.join(STORE_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let store = Store::open(&path)?;
    store.check_schema()?;
    let stored = store.stored_run()?;
    store.close()?;
    Ok(stored)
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

/// Runs (or resumes) the experiment in `dir` with `evaluators`. `progress` is called after each
/// committed generation, with the open store: the run holds it exclusively, so this is where
/// others may read it (the service answers reads of a running experiment there). The
/// evaluators are borrowed so that a sweep keeps one worker pool for all its runs.
pub fn run(
    config: ExperimentConfig,
    dir: &Path,
    evaluators: &Evaluators,
    mut progress: impl FnMut(&GenerationRow, &Store),
) -> anyhow::Result<RunSummary> {
    config.check().map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the run directory {}", dir.display()))?;
    let path = dir.join(STORE_FILE);
    let mut store = Store::open(&path)?;
    store.check_schema()?;
    let engine = engine_fingerprint();
    let settings_json = serde_json::to_string(&config.eval).expect("settings serialize");
    let mut runner = Runner {
        config: config.clone(),
        evaluator: evaluators,
        engine: engine.clone(),
        settings_json,
        cache: HashMap::new(),
    };

    let last = store.last_generation()?;
    let (mut genomes, mut fitness, mut best, start) = match last {
        None => {
            store.set_meta(&[
                ("schema_version", SCHEMA_VERSION.to_string()),
                ("config", config.to_toml()),
                ("engine", engine.clone()),
                ("code_version", env!("CARGO_PKG_VERSION").to_string()),
                ("host", hostname()),
                ("started_unix", now()),
                ("outcome", "running".into()),
            ])?;
            (Vec::new(), Vec::new(), None, 0)
        }
        Some(last) => {
            let stored = store.config()?;
            check_resumable(&stored, &config, last)?;
            let stored_engine = store.meta("engine")?.unwrap_or_default();
            if stored_engine != engine {
                bail!(
                    "this run was made with engine `{stored_engine}`, this build is `{engine}`: its results would differ, so it cannot be resumed here"
                );
            }
            if last == config.generations && store.meta("outcome")?.as_deref() == Some("finished") {
                // Nothing to do, and nothing is rewritten.
                let best = store
                    .generation(last)?
                    .and_then(|g| g.best_so_far.zip(g.best_so_far_at))
                    .map(|(f, (g, i))| (f, g, i));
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
            let fitness = rows.iter().map(|r| r.fitness).collect();
            let stats = store.generation(last)?.context("missing statistics")?;
            let best = stats
                .best_so_far
                .zip(stats.best_so_far_at)
                .map(|(f, (g, i))| (f, g, i));
            if config.reuse_fitness {
                for r in store.all_individuals()? {
                    let key = cache_key(&engine, &runner.settings_json, &r.genome);
                    runner.cache.entry(key).or_insert(evaluation_of(&r)?);
                }
            }
            store.set_meta(&[
                ("config", config.to_toml()),
                ("outcome", "running".into()),
                ("resumed_unix", now()),
            ])?;
            (genomes, fitness, best, last + 1)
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
        let json: Vec<String> = children.iter().map(Genome::to_json).collect();
        let results = match runner.evaluate(&children, &json) {
            Ok(r) => r,
            Err(e) if e.is::<Stopped>() => {
                // Asked to stop: the generation in progress is recomputed identically on resume.
                let _ = store.set_meta(&[("outcome", "interrupted".into())]);
                let _ = store.close();
                return Err(e.context(format!(
                    "generation {generation} was not committed; `modbots resume` continues the run"
                )));
            }
            Err(e) => {
                // Committed generations stay; the run can be resumed once workers are back.
                let _ = store.set_meta(&[("outcome", format!("failed: {e:#}"))]);
                let _ = store.close();
                return Err(e.context(format!("generation {generation} could not be evaluated; `modbots resume` continues the run")));
            }
        };
        let rows: Vec<IndividualRow> = results
            .iter()
            .enumerate()
            .map(|(i, (e, cached))| {
                row(
                    generation,
                    i,
                    json[i].clone(),
                    e,
                    parents[i],
                    logs[i].as_ref(),
                    *cached,
                )
            })
            .collect();
        let (stats_row, new_best) = stats(generation, &rows, best, started.elapsed().as_secs_f64());
        if let Err(e) = store.commit_generation(&stats_row, &rows) {
            let _ = store.set_meta(&[("outcome", format!("failed: {e:#}"))]);
            return Err(e);
        }
        progress(&stats_row, &store);
        best = new_best;
        fitness = rows.iter().map(|r| r.fitness).collect();
        genomes = children;
        generations_run += 1;
    }
    store.set_meta(&[("ended_unix", now()), ("outcome", "finished".into())])?;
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

/// Seconds since the Unix epoch, as text (the `*_unix` meta keys).
fn now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    secs.to_string()
}
