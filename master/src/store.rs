//! The run store: one SQLite file per run (`run.sqlite` in the run directory).
//!
//! Run directories often sit on network filesystems (Lustre, NFS), where WAL's shared-memory
//! index does not work across hosts. The store therefore uses WAL with
//! `locking_mode = EXCLUSIVE`: the shared memory stays inside the one master process that owns
//! the run, and a second master is refused while the first holds the file. `synchronous = FULL`
//! makes every committed generation durable.
//!
//! A generation is committed in one transaction: its individuals, its statistics and the
//! checkpoint marker. A crash therefore loses at most the generation in progress, and resuming
//! continues from the last committed one. The schema is documented in `docs/store.md`.

use anyhow::{Context, bail};
use modbots_common::experiment::ExperimentConfig;
use rusqlite::{Connection, OptionalExtension, params};
use std::path::Path;

/// Schema version written to `meta`.
pub const SCHEMA_VERSION: u32 = 1;

/// One stored individual.
#[derive(Debug, Clone, PartialEq)]
pub struct IndividualRow {
    /// Its generation (0 = the initial population).
    pub generation: u64,
    /// Its position in the generation.
    pub index: usize,
    /// The genome as JSON.
    pub genome: String,
    /// `ok` or `failed`.
    pub status: String,
    /// The fitness; `None` for a failed evaluation (NULL, never 0).
    pub fitness: Option<f64>,
    /// Why the evaluation failed.
    pub error: Option<String>,
    /// DFS indices of the expressed modules, as JSON.
    pub expressed: String,
    /// Number of expressed modules.
    pub expressed_count: usize,
    /// Genotype module count.
    pub genome_modules: usize,
    /// Index of the parent in the previous generation (None in generation 0).
    pub parent: Option<usize>,
    /// The mutation log as JSON (None in generation 0).
    pub mutations: Option<String>,
    /// Whether the episode stopped early.
    pub early_stopped: bool,
    /// Simulated time of the end observation.
    pub stop_time: f64,
    /// Whether the fitness was reused from an identical genome's evaluation.
    pub cached: bool,
}

/// The `individuals` columns in the order [`individual_row`] reads them.
const INDIVIDUAL_COLUMNS: &str = "generation, idx, genome, status, fitness, error, expressed, \
    expressed_count, genome_modules, parent, mutations, early_stopped, stop_time, cached";

fn individual_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<IndividualRow> {
    Ok(IndividualRow {
        generation: r.get::<_, i64>(0)? as u64,
        index: r.get::<_, i64>(1)? as usize,
        genome: r.get(2)?,
        status: r.get(3)?,
        fitness: r.get(4)?,
        error: r.get(5)?,
        expressed: r.get(6)?,
        expressed_count: r.get::<_, i64>(7)? as usize,
        genome_modules: r.get::<_, i64>(8)? as usize,
        parent: r.get::<_, Option<i64>>(9)?.map(|p| p as usize),
        mutations: r.get(10)?,
        early_stopped: r.get(11)?,
        stop_time: r.get(12)?,
        cached: r.get(13)?,
    })
}

/// Per-generation statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerationRow {
    /// The generation.
    pub generation: u64,
    /// Fitness statistics over the individuals with a fitness (None if all failed).
    pub max: Option<f64>,
    /// Mean fitness.
    pub mean: Option<f64>,
    /// Median fitness.
    pub median: Option<f64>,
    /// Minimum fitness.
    pub min: Option<f64>,
    /// Best fitness seen in any generation so far (strictly exceeding earlier ones to replace
    /// them).
    pub best_so_far: Option<f64>,
    /// Generation and index of that individual.
    pub best_so_far_at: Option<(u64, usize)>,
    /// Mean genotype module count.
    pub mean_genome_modules: f64,
    /// Mean expressed module count.
    pub mean_expressed_modules: f64,
    /// Individuals in the generation.
    pub evaluations: usize,
    /// Of those, fitnesses reused from identical genomes.
    pub cache_hits: usize,
    /// Of those, failed evaluations.
    pub failures: usize,
    /// Wall time the generation took, s.
    pub wall_seconds: f64,
}

/// An open run store.
pub struct Store {
    conn: Connection,
}

impl Store {
    /// Opens (creating if needed) the store at `path`, taking the exclusive lock.
    pub fn open(path: &Path) -> anyhow::Result<Store> {
        let conn = Connection::open(path)
            .with_context(|| format!("cannot open the store {}", path.display()))?;
        // Fail at once, not after a wait, when another master holds the run.
        conn.busy_timeout(std::time::Duration::ZERO)?;
        let in_use = |e: rusqlite::Error| {
            let busy = matches!(
                e.sqlite_error_code(),
                Some(rusqlite::ErrorCode::DatabaseBusy | rusqlite::ErrorCode::DatabaseLocked)
            );
            if busy {
                anyhow::anyhow!(
                    "the store {} is in use by another process (one master owns a run)",
                    path.display()
                )
            } else {
                anyhow::Error::new(e)
                    .context(format!("cannot configure the store {}", path.display()))
            }
        };
        conn.execute_batch(
            "PRAGMA locking_mode = EXCLUSIVE;
             PRAGMA journal_mode = WAL;
             PRAGMA synchronous = FULL;
             PRAGMA foreign_keys = ON;",
        )
        .map_err(in_use)?;
        // Take the lock now (EXCLUSIVE mode locks at the first write), so a second master
        // fails here with a clear message instead of later.
        conn.execute_batch("BEGIN IMMEDIATE; COMMIT;")
            .map_err(in_use)?;
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
             CREATE TABLE IF NOT EXISTS generations (
                 generation INTEGER PRIMARY KEY,
                 max REAL, mean REAL, median REAL, min REAL,
                 best_so_far REAL, best_so_far_generation INTEGER, best_so_far_index INTEGER,
                 mean_genome_modules REAL NOT NULL, mean_expressed_modules REAL NOT NULL,
                 evaluations INTEGER NOT NULL, cache_hits INTEGER NOT NULL, failures INTEGER NOT NULL,
                 wall_seconds REAL NOT NULL, committed_at TEXT NOT NULL);
             CREATE TABLE IF NOT EXISTS individuals (
                 generation INTEGER NOT NULL REFERENCES generations(generation),
                 idx INTEGER NOT NULL,
                 genome TEXT NOT NULL,
                 status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
                 fitness REAL CHECK ((status = 'ok') = (fitness IS NOT NULL)),
                 error TEXT,
                 expressed TEXT NOT NULL,
                 expressed_count INTEGER NOT NULL,
                 genome_modules INTEGER NOT NULL,
                 parent INTEGER,
                 mutations TEXT,
                 early_stopped INTEGER NOT NULL,
                 stop_time REAL NOT NULL,
                 cached INTEGER NOT NULL,
                 PRIMARY KEY (generation, idx));",
        )
        .context("cannot create the store's tables")?;
        Ok(Store { conn })
    }

    /// Opens an existing store for reading only (export, replay, analysis): nothing is written
    /// and no lock is kept, so the file is exactly as the run left it. Fails clearly while a
    /// master owns the run.
    pub fn open_read_only(path: &Path) -> anyhow::Result<Store> {
        let conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .with_context(|| format!("cannot open the store {}", path.display()))?;
        let store = Store { conn };
        match store.last_generation() {
            Ok(_) => Ok(store),
            Err(e) => {
                let busy = e.downcast_ref::<rusqlite::Error>().is_some_and(|e| {
                    matches!(
                        e.sqlite_error_code(),
                        Some(
                            rusqlite::ErrorCode::DatabaseBusy | rusqlite::ErrorCode::DatabaseLocked
                        )
                    )
                });
                if busy {
                    bail!(
                        "the store {} is in use by a running master; read it when the run has stopped",
                        path.display()
                    );
                }
                Err(e.context(format!("{} is not a modbots run store", path.display())))
            }
        }
    }

    /// Ends the owner's session cleanly: checkpoints the WAL into the database and switches the
    /// file back to a rollback journal, so that readers (analysis tools, possibly on a network
    /// filesystem) can open `run.sqlite` alone, without WAL shared memory. The next owner
    /// switches it to WAL again.
    pub fn close(self) -> anyhow::Result<()> {
        self.conn
            .execute_batch("PRAGMA wal_checkpoint(TRUNCATE); PRAGMA journal_mode = DELETE;")
            .context("cannot close the store")?;
        Ok(())
    }

    /// Refuses a store written by another schema version.
    pub fn check_schema(&self) -> anyhow::Result<()> {
        match self.meta("schema_version")? {
            None => Ok(()),
            Some(v) if v == SCHEMA_VERSION.to_string() => Ok(()),
            Some(v) => {
                bail!("the store has schema version {v}; this build reads version {SCHEMA_VERSION}")
            }
        }
    }

    /// A `meta` value.
    pub fn meta(&self, key: &str) -> anyhow::Result<Option<String>> {
        Ok(self
            .conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0))
            .optional()?)
    }

    /// Sets `meta` values in one transaction.
    pub fn set_meta(&mut self, entries: &[(&str, String)]) -> anyhow::Result<()> {
        let tx = self.conn.transaction()?;
        for (k, v) in entries {
            tx.execute("INSERT INTO meta (key, value) VALUES (?1, ?2) ON CONFLICT(key) DO UPDATE SET value = ?2", params![k, v])?;
        }
        tx.commit()?;
        Ok(())
    }

    /// The run's configuration (written with its first generation).
    pub fn config(&self) -> anyhow::Result<ExperimentConfig> {
        let text = self
            .meta("config")?
            .context("the store holds no configuration")?;
        ExperimentConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("stored configuration: {e}"))
    }

    /// What the store holds: its configuration, last committed generation and whether the run
    /// finished (None while nothing is committed).
    pub fn stored_run(&self) -> anyhow::Result<Option<crate::run::StoredRun>> {
        let Some(last) = self.last_generation()? else {
            return Ok(None);
        };
        let config = self.config()?;
        let finished =
            self.meta("outcome")?.as_deref() == Some("finished") && last >= config.generations;
        Ok(Some(crate::run::StoredRun {
            config,
            last_generation: last,
            finished,
        }))
    }

    /// The last committed generation, if any.
    pub fn last_generation(&self) -> anyhow::Result<Option<u64>> {
        Ok(self
            .conn
            .query_row("SELECT MAX(generation) FROM generations", [], |r| {
                r.get::<_, Option<i64>>(0)
            })?
            .map(|g| g as u64))
    }

    /// Commits one generation: its individuals and statistics, atomically.
    pub fn commit_generation(
        &mut self,
        stats: &GenerationRow,
        individuals: &[IndividualRow],
    ) -> anyhow::Result<()> {
        let tx = self.conn.transaction()?;
        let (bg, bi) = stats
            .best_so_far_at
            .map_or((None, None), |(g, i)| (Some(g as i64), Some(i as i64)));
        tx.execute(
            "INSERT INTO generations VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, datetime('now'))",
            params![
                stats.generation as i64,
                stats.max,
                stats.mean,
                stats.median,
                stats.min,
                stats.best_so_far,
                bg,
                bi,
                stats.mean_genome_modules,
                stats.mean_expressed_modules,
                stats.evaluations as i64,
                stats.cache_hits as i64,
                stats.failures as i64,
                stats.wall_seconds
            ],
        )
        .with_context(|| format!("cannot store generation {}", stats.generation))?;
        {
            let mut insert = tx.prepare(
                "INSERT INTO individuals VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
            )?;
            for r in individuals {
                if r.generation != stats.generation {
                    bail!(
                        "individual of generation {} committed with generation {}",
                        r.generation,
                        stats.generation
                    );
                }
                insert.execute(params![
                    r.generation as i64,
                    r.index as i64,
                    r.genome,
                    r.status,
                    r.fitness,
                    r.error,
                    r.expressed,
                    r.expressed_count as i64,
                    r.genome_modules as i64,
                    r.parent.map(|p| p as i64),
                    r.mutations,
                    r.early_stopped,
                    r.stop_time,
                    r.cached
                ])?;
            }
        }
        tx.commit()
            .with_context(|| format!("cannot commit generation {}", stats.generation))?;
        Ok(())
    }

    /// The individuals of one generation, by index.
    pub fn individuals(&self, generation: u64) -> anyhow::Result<Vec<IndividualRow>> {
        let mut q = self.conn.prepare(&format!(
            "SELECT {INDIVIDUAL_COLUMNS} FROM individuals WHERE generation = ?1 ORDER BY idx"
        ))?;
        let rows = q.query_map([generation as i64], individual_row)?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// A generation's best individual: the highest fitness, the lowest index among equals (the
    /// one the best-so-far scan meets first). None if every evaluation failed. Reading one row
    /// keeps an analysis over hundreds of runs from decoding every genome.
    pub fn generation_best(&self, generation: u64) -> anyhow::Result<Option<IndividualRow>> {
        Ok(self
            .conn
            .query_row(
                &format!(
                    "SELECT {INDIVIDUAL_COLUMNS} FROM individuals
                     WHERE generation = ?1 AND fitness IS NOT NULL
                     ORDER BY fitness DESC, idx ASC LIMIT 1"
                ),
                [generation as i64],
                individual_row,
            )
            .optional()?)
    }

    /// Every stored (genome, outcome) pair, for rebuilding the fitness cache on resume.
    pub fn all_individuals(&self) -> anyhow::Result<Vec<IndividualRow>> {
        let last = self.last_generation()?.map_or(0, |g| g + 1);
        let mut out = Vec::new();
        for g in 0..last {
            out.extend(self.individuals(g)?);
        }
        Ok(out)
    }

    /// The statistics of one generation.
    pub fn generation(&self, generation: u64) -> anyhow::Result<Option<GenerationRow>> {
        Ok(self
            .conn
            .query_row(
                "SELECT generation, max, mean, median, min, best_so_far, best_so_far_generation, best_so_far_index,
                        mean_genome_modules, mean_expressed_modules, evaluations, cache_hits, failures, wall_seconds
                 FROM generations WHERE generation = ?1",
                [generation as i64],
                |r| {
                    let bg: Option<i64> = r.get(6)?;
                    let bi: Option<i64> = r.get(7)?;
                    Ok(GenerationRow {
                        generation: r.get::<_, i64>(0)? as u64,
                        max: r.get(1)?,
                        mean: r.get(2)?,
                        median: r.get(3)?,
                        min: r.get(4)?,
                        best_so_far: r.get(5)?,
                        best_so_far_at: bg.zip(bi).map(|(g, i)| (g as u64, i as usize)),
                        mean_genome_modules: r.get(8)?,
                        mean_expressed_modules: r.get(9)?,
                        evaluations: r.get::<_, i64>(10)? as usize,
                        cache_hits: r.get::<_, i64>(11)? as usize,
                        failures: r.get::<_, i64>(12)? as usize,
                        wall_seconds: r.get(13)?,
                    })
                },
            )
            .optional()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn individual(generation: u64, index: usize, fitness: Option<f64>) -> IndividualRow {
        IndividualRow {
            generation,
            index,
            genome: "{}".into(),
            status: if fitness.is_some() { "ok" } else { "failed" }.into(),
            fitness,
            error: fitness.is_none().then(|| "non-finite body state".into()),
            expressed: "[0]".into(),
            expressed_count: 1,
            genome_modules: 1,
            parent: None,
            mutations: None,
            early_stopped: false,
            stop_time: 22.0,
            cached: false,
        }
    }

    fn stats(generation: u64) -> GenerationRow {
        GenerationRow {
            generation,
            max: Some(1.0),
            mean: Some(1.0),
            median: Some(1.0),
            min: Some(1.0),
            best_so_far: Some(1.0),
            best_so_far_at: Some((0, 0)),
            mean_genome_modules: 1.0,
            mean_expressed_modules: 1.0,
            evaluations: 2,
            cache_hits: 0,
            failures: 1,
            wall_seconds: 0.1,
        }
    }

    #[test]
    fn generations_round_trip_and_failures_have_no_fitness() {
        let dir = std::env::temp_dir().join(format!("modbots-store-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.sqlite");
        let _ = std::fs::remove_file(&path);
        let mut s = Store::open(&path).unwrap();
        assert_eq!(s.last_generation().unwrap(), None);
        let rows = vec![individual(0, 0, Some(1.0)), individual(0, 1, None)];
        s.commit_generation(&stats(0), &rows).unwrap();
        assert_eq!(s.individuals(0).unwrap(), rows);
        assert_eq!(s.generation(0).unwrap(), Some(stats(0)));
        assert_eq!(s.last_generation().unwrap(), Some(0));
        // A failed individual stored with a fitness is refused by the schema, and the
        // transaction leaves nothing behind.
        let mut bad = individual(1, 0, None);
        bad.fitness = Some(0.0);
        assert!(s.commit_generation(&stats(1), &[bad]).is_err());
        assert_eq!(s.last_generation().unwrap(), Some(0));
        // One master owns a run: a second opener is refused with a clear message.
        let err = Store::open(&path)
            .err()
            .expect("second open must fail")
            .to_string();
        assert!(err.contains("in use by another process"), "{err}");
        drop(s);
        assert!(
            Store::open(&path).is_ok(),
            "the lock is released when the owner closes"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
