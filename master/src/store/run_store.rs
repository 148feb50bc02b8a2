//! The run store: one SQLite file per run (`run.sqlite` in the run directory).
//!
//! Run directories often sit on network filesystems (Lustre, NFS), where WAL's shared-memory
//! index does not work across hosts. The store therefore uses WAL with
//! `locking_mode = EXCLUSIVE`: the shared memory stays inside the one master process that owns
//! the run, and a second master is refused while the first holds the file. `synchronous = FULL`
//! makes every committed generation durable.
//!
//! A generation is committed in one transaction: its individuals and its statistics. A crash
//! therefore loses at most the generation in progress, and resuming continues from the last
//! committed one. The schema is documented in `docs/store.md`.

use super::migrate::{self, Schema, has_table};
use anyhow::{Context, bail};
use modbots_common::experiment::ExperimentConfig;
use modbots_common::{Evaluation, Status};
use rusqlite::{Connection, OptionalExtension, params};
use std::path::Path;

/// The store's file name inside a run directory.
pub const STORE_FILE: &str = "run.sqlite";

/// The schema version this build writes (also written to `meta.schema_version`).
pub const SCHEMA_VERSION: u32 = 1;

const SCHEMA: Schema = Schema {
    kind: "run store",
    migrations: &[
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
    ],
    legacy: legacy_version,
};

/// Run stores made before `user_version` was set are version 1 when `meta.schema_version`
/// says 1, or when their tables exist and nothing was committed yet (no `schema_version`).
fn legacy_version(conn: &Connection) -> anyhow::Result<Option<u32>> {
    if !has_table(conn, "meta")? {
        return Ok(None);
    }
    let recorded: Option<String> = conn
        .query_row(
            "SELECT value FROM meta WHERE key = 'schema_version'",
            [],
            |r| r.get(0),
        )
        .optional()?;
    match recorded.as_deref() {
        None | Some("1") => Ok(Some(1)),
        Some(v) => bail!("the run store records an unknown schema version {v:?}"),
    }
}

/// Max, mean, median and min of a generation's fitnesses (failed evaluations left out).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitnessStats {
    /// The highest fitness.
    pub max: f64,
    /// The mean fitness.
    pub mean: f64,
    /// The median fitness (the mean of the two middle ones for an even count).
    pub median: f64,
    /// The lowest fitness.
    pub min: f64,
}

impl FitnessStats {
    /// The four columns as the store, the wire and `export` keep them: max, mean, median and
    /// min, all `None` when no individual of the generation has a fitness.
    pub fn columns(stats: Option<FitnessStats>) -> [Option<f64>; 4] {
        match stats {
            Some(FitnessStats {
                max,
                mean,
                median,
                min,
            }) => [Some(max), Some(mean), Some(median), Some(min)],
            None => [None; 4],
        }
    }

    /// The statistics of four stored columns (`None` unless all four are set).
    pub fn from_columns(columns: [Option<f64>; 4]) -> Option<FitnessStats> {
        match columns {
            [Some(max), Some(mean), Some(median), Some(min)] => Some(FitnessStats {
                max,
                mean,
                median,
                min,
            }),
            _ => None,
        }
    }
}

/// The best individual so far: its fitness and where it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Best {
    /// Its fitness.
    pub fitness: f64,
    /// Its generation.
    pub generation: u64,
    /// Its index in the generation.
    pub index: usize,
}

/// How a run stands, as `meta.outcome` and the run index record it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// In progress (or killed outright: nothing said otherwise).
    Running,
    /// Every generation is committed.
    Finished,
    /// Stopped on request; `modbots resume` continues it.
    Interrupted,
    /// Ended by an error (the committed generations stay).
    Failed(String),
}

impl Outcome {
    /// The text stored for it: `running`, `finished`, `interrupted` or `failed: <error>`.
    pub fn text(&self) -> String {
        match self {
            Outcome::Running => "running".into(),
            Outcome::Finished => "finished".into(),
            Outcome::Interrupted => "interrupted".into(),
            Outcome::Failed(why) => format!("failed: {why}"),
        }
    }
}

/// One stored individual.
#[derive(Debug, Clone, PartialEq)]
pub struct IndividualRow {
    /// Its generation (0 = the initial population).
    pub generation: u64,
    /// Its position in the generation.
    pub index: usize,
    /// The genome as JSON.
    pub genome: String,
    /// Its evaluation (`sim_steps` is not stored: `None` when read back).
    pub evaluation: Evaluation,
    /// Index of the parent in the previous generation (None in generation 0).
    pub parent: Option<usize>,
    /// The mutation log as JSON (None in generation 0).
    pub mutations: Option<String>,
    /// Whether the fitness was reused from an identical genome's evaluation.
    pub cached: bool,
}

impl IndividualRow {
    /// The fitness (None for a failed evaluation).
    pub fn fitness(&self) -> Option<f64> {
        self.evaluation.fitness
    }

    /// The expressed module indices as the store keeps them: a JSON array.
    pub fn expressed_json(&self) -> String {
        serde_json::to_string(&self.evaluation.expressed).expect("indices serialize")
    }
}

/// The `individuals` columns in the order [`individual_row`] reads them.
const INDIVIDUAL_COLUMNS: &str = "generation, idx, genome, status, fitness, error, expressed, \
    expressed_count, genome_modules, parent, mutations, early_stopped, stop_time, cached";

fn individual_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<IndividualRow> {
    let generation = r.get::<_, i64>(0)? as u64;
    let index = r.get::<_, i64>(1)? as usize;
    let status: String = r.get(3)?;
    let error: Option<String> = r.get(5)?;
    let expressed_text: String = r.get(6)?;
    let expressed: Vec<usize> = serde_json::from_str(&expressed_text).map_err(|e| {
        rusqlite::Error::FromSqlConversionFailure(
            6,
            rusqlite::types::Type::Text,
            format!("expressed modules of generation {generation} individual {index}: {e}").into(),
        )
    })?;
    Ok(IndividualRow {
        generation,
        index,
        genome: r.get(2)?,
        evaluation: Evaluation {
            status: match status.as_str() {
                "ok" => Status::Ok,
                _ => Status::Failed {
                    reason: error.unwrap_or_default(),
                },
            },
            fitness: r.get(4)?,
            expressed,
            genome_modules: r.get::<_, i64>(8)? as usize,
            early_stopped: r.get(11)?,
            stop_time: r.get(12)?,
            sim_steps: None,
        },
        parent: r.get::<_, Option<i64>>(9)?.map(|p| p as usize),
        mutations: r.get(10)?,
        cached: r.get(13)?,
    })
}

/// Per-generation statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerationRow {
    /// The generation.
    pub generation: u64,
    /// Fitness statistics over the individuals with a fitness (None if all failed).
    pub fitness: Option<FitnessStats>,
    /// The best individual of this or any earlier generation (a later one replaces it only if
    /// strictly fitter).
    pub best_so_far: Option<Best>,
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

fn busy(e: &rusqlite::Error) -> bool {
    matches!(
        e.sqlite_error_code(),
        Some(rusqlite::ErrorCode::DatabaseBusy | rusqlite::ErrorCode::DatabaseLocked)
    )
}

/// An open run store.
pub struct RunStore {
    conn: Connection,
}

impl RunStore {
    /// Opens (creating if needed) the store at `path`, taking the exclusive lock, and brings a
    /// new file to the current schema.
    pub fn open(path: &Path) -> anyhow::Result<RunStore> {
        let conn = Connection::open(path)
            .with_context(|| format!("cannot open the store {}", path.display()))?;
        // Fail at once, not after a wait, when another master holds the run.
        conn.busy_timeout(std::time::Duration::ZERO)?;
        let in_use = |e: rusqlite::Error| {
            if busy(&e) {
                anyhow::anyhow!(
                    "the store {} is in use by another process (one master owns a run)",
                    path.display()
                )
            } else {
                anyhow::Error::new(e)
                    .context(format!("cannot configure the store {}", path.display()))
            }
        };
        // A file of a newer schema is refused before its journal mode is touched.
        if let Err(e) = migrate::check_writable(&conn, &SCHEMA) {
            return Err(match e.downcast::<rusqlite::Error>() {
                Ok(e) => in_use(e),
                Err(e) => e.context(format!("the store {}", path.display())),
            });
        }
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
        let mut store = RunStore { conn };
        migrate::migrate(&mut store.conn, &SCHEMA)
            .with_context(|| format!("the store {}", path.display()))?;
        Ok(store)
    }

    /// Opens an existing store for reading only (export, replay, analysis): nothing is written
    /// and no lock is kept, so the file is exactly as the run left it. Fails clearly while a
    /// master owns the run, and for a file of a newer schema.
    pub fn open_read_only(path: &Path) -> anyhow::Result<RunStore> {
        let conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .with_context(|| format!("cannot open the store {}", path.display()))?;
        match migrate::check_readable(&conn, &SCHEMA) {
            Ok(_) => Ok(RunStore { conn }),
            Err(e) => {
                if e.downcast_ref::<rusqlite::Error>().is_some_and(busy) {
                    bail!(
                        "the store {} is in use by a running master; read it when the run has stopped",
                        path.display()
                    );
                }
                Err(e.context(format!(
                    "{} is not a readable modbots run store",
                    path.display()
                )))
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

    /// Records how the run stands.
    pub fn set_outcome(&mut self, outcome: &Outcome) -> anyhow::Result<()> {
        self.set_meta(&[("outcome", outcome.text())])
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
    pub fn stored_run(&self) -> anyhow::Result<Option<StoredRun>> {
        let Some(last) = self.last_generation()? else {
            return Ok(None);
        };
        let config = self.config()?;
        let finished = self.meta("outcome")?.as_deref() == Some(Outcome::Finished.text().as_str())
            && last >= config.generations;
        Ok(Some(StoredRun {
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
        let GenerationRow {
            generation,
            fitness,
            best_so_far,
            mean_genome_modules,
            mean_expressed_modules,
            evaluations,
            cache_hits,
            failures,
            wall_seconds,
        } = stats;
        let [max, mean, median, min] = FitnessStats::columns(*fitness);
        let tx = self.conn.transaction()?;
        tx.execute(
            "INSERT INTO generations VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, datetime('now'))",
            params![
                *generation as i64,
                max,
                mean,
                median,
                min,
                best_so_far.map(|b| b.fitness),
                best_so_far.map(|b| b.generation as i64),
                best_so_far.map(|b| b.index as i64),
                mean_genome_modules,
                mean_expressed_modules,
                *evaluations as i64,
                *cache_hits as i64,
                *failures as i64,
                wall_seconds
            ],
        )
        .with_context(|| format!("cannot store generation {generation}"))?;
        {
            let mut insert = tx.prepare(
                "INSERT INTO individuals VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
            )?;
            for r in individuals {
                let expressed = r.expressed_json();
                let IndividualRow {
                    generation: at,
                    index,
                    genome,
                    evaluation:
                        Evaluation {
                            status,
                            fitness,
                            expressed: expressed_modules,
                            genome_modules,
                            early_stopped,
                            stop_time,
                            sim_steps: _,
                        },
                    parent,
                    mutations,
                    cached,
                } = r;
                if at != generation {
                    bail!("individual of generation {at} committed with generation {generation}");
                }
                insert.execute(params![
                    *at as i64,
                    *index as i64,
                    genome,
                    status.name(),
                    fitness,
                    status.reason(),
                    expressed,
                    expressed_modules.len() as i64,
                    *genome_modules as i64,
                    parent.map(|p| p as i64),
                    mutations,
                    early_stopped,
                    stop_time,
                    cached
                ])?;
            }
        }
        tx.commit()
            .with_context(|| format!("cannot commit generation {generation}"))?;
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

    /// One stored individual, if it exists.
    pub fn individual(
        &self,
        generation: u64,
        index: usize,
    ) -> anyhow::Result<Option<IndividualRow>> {
        Ok(self
            .conn
            .query_row(
                &format!(
                    "SELECT {INDIVIDUAL_COLUMNS} FROM individuals WHERE generation = ?1 AND idx = ?2"
                ),
                params![generation as i64, index as i64],
                individual_row,
            )
            .optional()?)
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

    /// Every stored individual, generation by generation (for rebuilding the fitness cache on
    /// resume).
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
                    let stats: [Option<f64>; 4] = [r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?];
                    let best: (Option<f64>, Option<i64>, Option<i64>) = (r.get(5)?, r.get(6)?, r.get(7)?);
                    Ok(GenerationRow {
                        generation: r.get::<_, i64>(0)? as u64,
                        fitness: FitnessStats::from_columns(stats),
                        best_so_far: match best {
                            (Some(fitness), Some(g), Some(i)) => Some(Best {
                                fitness,
                                generation: g as u64,
                                index: i as usize,
                            }),
                            _ => None,
                        },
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

    /// Every committed generation's statistics, in order.
    pub fn generations(&self) -> anyhow::Result<Vec<GenerationRow>> {
        let last = self.last_generation()?;
        let mut out = Vec::new();
        for g in 0..last.map_or(0, |l| l + 1) {
            out.push(
                self.generation(g)?
                    .with_context(|| format!("generation {g} is missing"))?,
            );
        }
        Ok(out)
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
            evaluation: Evaluation {
                status: match fitness {
                    Some(_) => Status::Ok,
                    None => Status::Failed {
                        reason: "non-finite body state".into(),
                    },
                },
                fitness,
                expressed: vec![0],
                genome_modules: 1,
                early_stopped: false,
                stop_time: 22.0,
                sim_steps: None,
            },
            parent: None,
            mutations: None,
            cached: false,
        }
    }

    fn stats(generation: u64) -> GenerationRow {
        GenerationRow {
            generation,
            fitness: Some(FitnessStats {
                max: 1.0,
                mean: 1.0,
                median: 1.0,
                min: 1.0,
            }),
            best_so_far: Some(Best {
                fitness: 1.0,
                generation: 0,
                index: 0,
            }),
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
        let mut s = RunStore::open(&path).unwrap();
        assert_eq!(s.last_generation().unwrap(), None);
        let rows = vec![individual(0, 0, Some(1.0)), individual(0, 1, None)];
        s.commit_generation(&stats(0), &rows).unwrap();
        assert_eq!(s.individuals(0).unwrap(), rows);
        assert_eq!(s.individual(0, 1).unwrap().as_ref(), Some(&rows[1]));
        assert_eq!(s.generation(0).unwrap(), Some(stats(0)));
        assert_eq!(s.last_generation().unwrap(), Some(0));
        // A failed individual stored with a fitness is refused by the schema, and the
        // transaction leaves nothing behind.
        let mut bad = individual(1, 0, None);
        bad.evaluation.fitness = Some(0.0);
        assert!(s.commit_generation(&stats(1), &[bad]).is_err());
        assert_eq!(s.last_generation().unwrap(), Some(0));
        // One master owns a run: a second opener is refused with a clear message.
        let err = RunStore::open(&path)
            .err()
            .expect("second open must fail")
            .to_string();
        assert!(err.contains("in use by another process"), "{err}");
        drop(s);
        assert!(
            RunStore::open(&path).is_ok(),
            "the lock is released when the owner closes"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
