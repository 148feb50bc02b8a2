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

use super::genomes::{
    self, DeltaCompressor, EncodedGenome, GenomeCodec, GenomeDigest, StoredGenome,
};
use super::migrate::{self, Migration, Schema, has_table};
use super::mutation_logs::MutationLogCodec;
use anyhow::{Context, bail};
use modbots_common::experiment::ExperimentConfig;
use modbots_common::{Evaluation, Status};
use rusqlite::{Connection, OptionalExtension, params};
use std::cell::RefCell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The store's file name inside a run directory.
pub const STORE_FILE: &str = "run.sqlite";

/// The schema version this build writes (also written to `meta.schema_version`).
pub const SCHEMA_VERSION: u32 = 3;

/// The page size of a new store file, bytes. A page holds whole rows, and a delta frame of a
/// centralized genome is about a kilobyte, so with SQLite's default of 4,096 a page held three
/// or four and left up to a row's worth unfilled; at 16,384 a centralized run's file is 5 %
/// smaller, and larger pages cost more again (every small table takes a page of its own)
/// (`docs/store.md`, "Page size"). Not part of the format: readers take a file's page size
/// from its header.
const PAGE_SIZE: u32 = 16_384;

const SCHEMA: Schema = Schema {
    kind: "run store",
    migrations: &[
        Migration::Sql(VERSION_1),
        Migration::Code(to_version_2),
        Migration::Code(to_version_3),
    ],
    legacy: legacy_version,
};

/// Version 1: genomes and mutation logs as text in each individual's row.
const VERSION_1: &str =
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
             PRIMARY KEY (generation, idx));";

/// Version 2's individuals: the genome is a row of `genomes` ([`genomes`]), the mutation log a
/// zstd frame ([`mutation_logs`]), and the small rows are kept in key order without a rowid.
const INDIVIDUALS_V2: &str = "CREATE TABLE individuals_v2 (
        generation INTEGER NOT NULL REFERENCES generations(generation),
        idx INTEGER NOT NULL,
        genome_id INTEGER NOT NULL REFERENCES genomes(id),
        status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
        fitness REAL CHECK ((status = 'ok') = (fitness IS NOT NULL)),
        error TEXT,
        expressed TEXT NOT NULL,
        expressed_count INTEGER NOT NULL,
        genome_modules INTEGER NOT NULL,
        parent INTEGER,
        mutations BLOB,
        early_stopped INTEGER NOT NULL,
        stop_time REAL NOT NULL,
        cached INTEGER NOT NULL,
        PRIMARY KEY (generation, idx)) WITHOUT ROWID;";

/// Version 1 to 2: every genome into the genome table, compressed against its parent, and
/// every mutation log compressed; the other columns are copied as they are. Generation by
/// generation, so only two generations' texts are held at once.
fn to_version_2(tx: &rusqlite::Transaction<'_>) -> anyhow::Result<()> {
    tx.execute_batch(genomes::CREATE_TABLE)?;
    tx.execute_batch(INDIVIDUALS_V2)?;
    let mut genome_codec = GenomeCodec::new(2)?;
    let mut log_codec = MutationLogCodec::new()?;
    let mut read = tx.prepare(
        "SELECT generation, idx, genome, parent, mutations FROM individuals ORDER BY generation, idx",
    )?;
    let mut copy = tx.prepare(
        "INSERT INTO individuals_v2 SELECT generation, idx, ?3, status, fitness, error, expressed,
             expressed_count, genome_modules, parent, ?4, early_stopped, stop_time, cached
         FROM individuals WHERE generation = ?1 AND idx = ?2",
    )?;
    let mut previous = Parents::default();
    let mut current = Parents::default();
    let mut rows = read.query([])?;
    while let Some(r) = rows.next()? {
        let (generation, index): (i64, i64) = (r.get(0)?, r.get(1)?);
        let (text, parent, log): (String, Option<i64>, Option<String>) =
            (r.get(2)?, r.get(3)?, r.get(4)?);
        if current.generation != Some(generation as u64) {
            previous = std::mem::take(&mut current);
            current.generation = Some(generation as u64);
        }
        let base = match previous.generation {
            Some(g) if g + 1 == generation as u64 => parent.and_then(|p| previous.get(p as usize)),
            _ => None,
        };
        let stored = genome_codec
            .put(
                tx,
                &EncodedGenome::json(text),
                base,
                &mut DeltaCompressor::new()?,
            )
            .with_context(|| format!("genome {generation}/{index}"))?;
        let log = log.map(|l| log_codec.encode(&l)).transpose()?;
        copy.execute(params![generation, index, stored.id, log])?;
        current.set(index as usize, stored);
    }
    drop(rows);
    drop((read, copy));
    tx.execute_batch(
        "DROP TABLE individuals;
         ALTER TABLE individuals_v2 RENAME TO individuals;
         UPDATE meta SET value = '2' WHERE key = 'schema_version';",
    )?;
    Ok(())
}

/// Version 2 to 3: the genome table's `encoding` column ([`genomes::ADD_ENCODING`]); what is
/// stored stays as it is.
fn to_version_3(tx: &rusqlite::Transaction<'_>) -> anyhow::Result<()> {
    tx.execute_batch(genomes::ADD_ENCODING)?;
    tx.execute_batch("UPDATE meta SET value = '3' WHERE key = 'schema_version';")?;
    Ok(())
}

/// One generation's stored genomes by index: the parents of the next generation's deltas.
#[derive(Default)]
struct Parents {
    generation: Option<u64>,
    genomes: Vec<Option<StoredGenome>>,
}

impl Parents {
    fn get(&self, index: usize) -> Option<&StoredGenome> {
        self.genomes.get(index).and_then(Option::as_ref)
    }

    fn set(&mut self, index: usize, genome: StoredGenome) {
        if self.genomes.len() <= index {
            self.genomes.resize(index + 1, None);
        }
        self.genomes[index] = Some(genome);
    }
}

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
        expressed_json(&self.evaluation.expressed)
    }
}

/// Expressed module indices as the store keeps them: a JSON array.
fn expressed_json(expressed: &[usize]) -> String {
    serde_json::to_string(expressed).expect("indices serialize")
}

/// An individual of the generation being committed ([`RunStore::commit`]): what its row keeps,
/// with its genome encoded (and hashed) once by the caller.
#[derive(Debug, Clone, Copy)]
pub struct NewIndividual<'a> {
    /// Its generation: the one being committed.
    pub generation: u64,
    /// Its position in the generation.
    pub index: usize,
    /// Its genome.
    pub genome: &'a EncodedGenome,
    /// Its evaluation (`sim_steps` is not stored).
    pub evaluation: &'a Evaluation,
    /// Index of the parent in the previous generation (None in generation 0).
    pub parent: Option<usize>,
    /// The mutation log as JSON (None in generation 0).
    pub mutations: Option<&'a str>,
    /// Whether the fitness was reused from an identical genome's evaluation.
    pub cached: bool,
}

/// The `individuals` columns of a version 1 store, in the order [`individual_row`] reads them.
const INDIVIDUAL_COLUMNS_V1: &str = "generation, idx, genome, status, fitness, error, expressed, \
    expressed_count, genome_modules, parent, mutations, early_stopped, stop_time, cached";
/// The same of a version 2 store: a genome id where version 1 has its text, and a frame for
/// the mutation log.
const INDIVIDUAL_COLUMNS_V2: &str = "generation, idx, genome_id, status, fitness, error, expressed, \
    expressed_count, genome_modules, parent, mutations, early_stopped, stop_time, cached";

/// An individual as its row holds it: the genome and the mutation log still packed in a
/// version 2 store.
struct PackedRow {
    row: IndividualRow,
    genome: Packed<i64>,
    mutations: Option<Packed<Vec<u8>>>,
}

/// A column of either version: text as it is (version 1) or packed (version 2).
enum Packed<T> {
    Text(String),
    Packed(T),
}

fn individual_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<PackedRow> {
    use rusqlite::types::ValueRef;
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
    let genome = match r.get_ref(2)? {
        ValueRef::Integer(id) => Packed::Packed(id),
        _ => Packed::Text(r.get(2)?),
    };
    let mutations = match r.get_ref(10)? {
        ValueRef::Null => None,
        ValueRef::Blob(frame) => Some(Packed::Packed(frame.to_vec())),
        _ => Some(Packed::Text(r.get(10)?)),
    };
    let row = IndividualRow {
        generation,
        index,
        genome: String::new(),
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
        mutations: None,
        cached: r.get(13)?,
    };
    Ok(PackedRow {
        row,
        genome,
        mutations,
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
    /// The file's schema version: [`SCHEMA_VERSION`] once opened for writing, 1 to 3 for
    /// reading.
    version: u32,
    codecs: RefCell<Codecs>,
    /// The last committed generation's genomes, which the next generation is compressed
    /// against (read from the file when a run resumes).
    parents: Parents,
}

/// The version 2 columns' compression, with its cache of texts.
struct Codecs {
    genomes: GenomeCodec,
    logs: MutationLogCodec,
}

impl Codecs {
    /// The codecs of a file of schema `version`.
    fn new(version: u32) -> anyhow::Result<RefCell<Codecs>> {
        Ok(RefCell::new(Codecs {
            genomes: GenomeCodec::new(version)?,
            logs: MutationLogCodec::new()?,
        }))
    }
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
                anyhow::Error::new(InUse(format!(
                    "the store {} is in use by another process (one master owns a run)",
                    path.display()
                )))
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
        // The page size only takes for a new, empty file, and must come before the WAL.
        conn.execute_batch(&format!(
            "PRAGMA page_size = {PAGE_SIZE};
             PRAGMA locking_mode = EXCLUSIVE;
             PRAGMA journal_mode = WAL;
             PRAGMA synchronous = FULL;
             PRAGMA foreign_keys = ON;"
        ))
        .map_err(in_use)?;
        // Take the lock now (EXCLUSIVE mode locks at the first write), so a second master
        // fails here with a clear message instead of later.
        conn.execute_batch("BEGIN IMMEDIATE; COMMIT;")
            .map_err(in_use)?;
        let mut conn = conn;
        let from = migrate::version(&conn, &SCHEMA)?;
        if from > 0 && from < SCHEMA_VERSION {
            tracing::info!(
                store = %path.display(),
                "migrating the run store from schema version {from} to {SCHEMA_VERSION}"
            );
        }
        let version = migrate::migrate(&mut conn, &SCHEMA)
            .with_context(|| format!("the store {}", path.display()))?;
        conn.execute_batch(genomes::DROP_KEY_INDEX)
            .with_context(|| format!("cannot drop the key index of {}", path.display()))?;
        if from == 1 {
            // The version 1 genome texts are freed pages now: give them back.
            conn.execute_batch("VACUUM")
                .with_context(|| format!("cannot compact the migrated store {}", path.display()))?;
        }
        Ok(RunStore {
            conn,
            version,
            codecs: Codecs::new(version)?,
            parents: Parents::default(),
        })
    }

    /// Opens an existing store for reading only (export, replay, analysis): nothing is written
    /// and no lock is kept, so the file is exactly as the run left it. Fails clearly while a
    /// master owns the run, and for a file of a newer schema.
    pub fn open_read_only(path: &Path) -> anyhow::Result<RunStore> {
        let conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .with_context(|| format!("cannot open the store {}", path.display()))?;
        match migrate::check_readable(&conn, &SCHEMA) {
            Ok(version) => Ok(RunStore {
                conn,
                version,
                codecs: Codecs::new(version)?,
                parents: Parents::default(),
            }),
            Err(e) => {
                if e.downcast_ref::<rusqlite::Error>().is_some_and(busy) {
                    bail!(InUse(format!(
                        "the store {} is in use by a running master; read it when the run has stopped",
                        path.display()
                    )));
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
        if self.conn.is_readonly(rusqlite::MAIN_DB)? {
            // A reader has nothing to hand back, and may not checkpoint a WAL that a killed
            // master left behind.
            return Ok(());
        }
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

    /// Commits a generation whose genomes are given as texts, each stored as it is (its JSON
    /// text, not its wire bytes): for callers that hold rows as readers return them. The run
    /// loop commits encoded genomes ([`RunStore::commit`]).
    pub fn commit_generation(
        &mut self,
        stats: &GenerationRow,
        individuals: &[IndividualRow],
    ) -> anyhow::Result<()> {
        let genomes: Vec<EncodedGenome> = individuals
            .iter()
            .map(|r| EncodedGenome::json(r.genome.clone()))
            .collect();
        let new: Vec<NewIndividual<'_>> = individuals
            .iter()
            .zip(&genomes)
            .map(|(r, genome)| {
                let IndividualRow {
                    generation,
                    index,
                    genome: _,
                    evaluation,
                    parent,
                    mutations,
                    cached,
                } = r;
                NewIndividual {
                    generation: *generation,
                    index: *index,
                    genome,
                    evaluation,
                    parent: *parent,
                    mutations: mutations.as_deref(),
                    cached: *cached,
                }
            })
            .collect();
        self.commit(stats, &new)
    }

    /// Commits one generation: its individuals and statistics, atomically. Each genome is
    /// stored once, compressed against its parent's (`genomes`).
    pub fn commit(
        &mut self,
        stats: &GenerationRow,
        individuals: &[NewIndividual<'_>],
    ) -> anyhow::Result<()> {
        self.load_parents(stats.generation)?;
        let written = self.write_generation(stats, individuals);
        match written {
            Ok(current) => {
                self.parents = current;
                Ok(())
            }
            Err(e) => {
                // The rolled-back genomes' ids will be given out again.
                self.codecs.get_mut().genomes.forget();
                Err(match self.conn.path().filter(|_| disk_full(&e)) {
                    Some(path) => full_disk(Path::new(path), stats.generation, e),
                    None => e,
                })
            }
        }
    }

    /// Makes [`RunStore::parents`] the genomes of the generation before `generation` (read
    /// from the file when the last commit was not that generation: a resumed run).
    fn load_parents(&mut self, generation: u64) -> anyhow::Result<()> {
        let Some(previous) = generation.checked_sub(1) else {
            self.parents = Parents::default();
            return Ok(());
        };
        if self.parents.generation == Some(previous) {
            return Ok(());
        }
        let ids: Vec<(i64, i64)> = self
            .conn
            .prepare("SELECT idx, genome_id FROM individuals WHERE generation = ?1")?
            .query_map([previous as i64], |r| Ok((r.get(0)?, r.get(1)?)))?
            .collect::<Result<_, _>>()?;
        let codecs = self.codecs.get_mut();
        let mut parents = Parents {
            generation: Some(previous),
            genomes: Vec::new(),
        };
        for (index, id) in ids {
            parents.set(index as usize, codecs.genomes.get(&self.conn, id)?);
        }
        self.parents = parents;
        Ok(())
    }

    /// The transaction of [`RunStore::commit_generation`]; returns the generation's genomes.
    fn write_generation(
        &mut self,
        stats: &GenerationRow,
        individuals: &[NewIndividual<'_>],
    ) -> anyhow::Result<Parents> {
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
        let codecs = self.codecs.get_mut();
        let tx = self.conn.transaction()?;
        // Both statements are cached: preparing them for every generation was about 1 % of
        // the master's CPU in `modbots bench-cluster`.
        tx.prepare_cached(
            "INSERT INTO generations VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, datetime('now'))",
        )?
        .execute(params![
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
        let mut current = Parents {
            generation: Some(*generation),
            genomes: Vec::new(),
        };
        {
            let mut deltas = DeltaCompressor::new()?;
            let mut insert = tx.prepare_cached(
                "INSERT INTO individuals VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
            )?;
            for r in individuals {
                let NewIndividual {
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
                let expressed = expressed_json(expressed_modules);
                if at != generation {
                    bail!("individual of generation {at} committed with generation {generation}");
                }
                let base = parent.and_then(|p| self.parents.get(p));
                let stored = codecs
                    .genomes
                    .put(&tx, genome, base, &mut deltas)
                    .with_context(|| format!("cannot store genome {at}/{index}"))?;
                let log = mutations.map(|l| codecs.logs.encode(l)).transpose()?;
                insert.execute(params![
                    *at as i64,
                    *index as i64,
                    stored.id,
                    status.name(),
                    fitness,
                    status.reason(),
                    expressed,
                    expressed_modules.len() as i64,
                    *genome_modules as i64,
                    parent.map(|p| p as i64),
                    log,
                    early_stopped,
                    stop_time,
                    cached
                ])?;
                current.set(*index, stored);
            }
        }
        tx.commit()
            .with_context(|| format!("cannot commit generation {generation}"))?;
        Ok(current)
    }

    /// The `individuals` columns of this file's version.
    fn columns(&self) -> &'static str {
        match self.version {
            1 => INDIVIDUAL_COLUMNS_V1,
            _ => INDIVIDUAL_COLUMNS_V2,
        }
    }

    /// A row's individual, its genome and mutation log unpacked.
    fn unpack(&self, packed: PackedRow) -> anyhow::Result<IndividualRow> {
        let PackedRow {
            mut row,
            genome,
            mutations,
        } = packed;
        let codecs = &mut *self.codecs.borrow_mut();
        row.genome = match genome {
            Packed::Text(text) => text,
            Packed::Packed(id) => codecs
                .genomes
                .get(&self.conn, id)
                .and_then(|g| g.text())
                .with_context(|| format!("genome {}/{}", row.generation, row.index))?,
        };
        row.mutations = match mutations {
            None => None,
            Some(Packed::Text(text)) => Some(text),
            Some(Packed::Packed(frame)) => Some(
                codecs
                    .logs
                    .decode(&frame)
                    .with_context(|| format!("individual {}/{}", row.generation, row.index))?,
            ),
        };
        Ok(row)
    }

    /// The individuals of one generation, by index.
    pub fn individuals(&self, generation: u64) -> anyhow::Result<Vec<IndividualRow>> {
        self.packed_rows(generation)?
            .into_iter()
            .map(|r| self.unpack(r))
            .collect()
    }

    /// The rows of one generation, by index, their genomes and logs still packed.
    fn packed_rows(&self, generation: u64) -> anyhow::Result<Vec<PackedRow>> {
        let mut q = self.conn.prepare_cached(&format!(
            "SELECT {} FROM individuals WHERE generation = ?1 ORDER BY idx",
            self.columns()
        ))?;
        Ok(q.query_map([generation as i64], individual_row)?
            .collect::<Result<Vec<_>, _>>()?)
    }

    /// One stored individual, if it exists.
    pub fn individual(
        &self,
        generation: u64,
        index: usize,
    ) -> anyhow::Result<Option<IndividualRow>> {
        self.conn
            .query_row(
                &format!(
                    "SELECT {} FROM individuals WHERE generation = ?1 AND idx = ?2",
                    self.columns()
                ),
                params![generation as i64, index as i64],
                individual_row,
            )
            .optional()?
            .map(|r| self.unpack(r))
            .transpose()
    }

    /// A generation's best individual: the highest fitness, the lowest index among equals (the
    /// one the best-so-far scan meets first). None if every evaluation failed. Reading one row
    /// keeps an analysis over hundreds of runs from decoding every genome.
    pub fn generation_best(&self, generation: u64) -> anyhow::Result<Option<IndividualRow>> {
        self.conn
            .query_row(
                &format!(
                    "SELECT {} FROM individuals
                     WHERE generation = ?1 AND fitness IS NOT NULL
                     ORDER BY fitness DESC, idx ASC LIMIT 1",
                    self.columns()
                ),
                [generation as i64],
                individual_row,
            )
            .optional()?
            .map(|r| self.unpack(r))
            .transpose()
    }

    /// The file's schema version (1 to 3; a store opened for writing is at [`SCHEMA_VERSION`]).
    pub fn schema_version(&self) -> u32 {
        self.version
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

    /// Every stored individual's evaluation with the digest of its genome's wire bytes (the
    /// fitness cache's key, whatever the genome's stored encoding), generation by generation:
    /// for rebuilding the cache on resume. A genome stored once is decoded once.
    pub fn evaluated_digests(&self) -> anyhow::Result<Vec<(GenomeDigest, Evaluation)>> {
        let last = self.last_generation()?.map_or(0, |g| g + 1);
        let mut known: HashMap<i64, GenomeDigest> = HashMap::new();
        let mut out = Vec::new();
        for g in 0..last {
            let rows = self.packed_rows(g)?;
            let codecs = &mut *self.codecs.borrow_mut();
            for PackedRow { row, genome, .. } in rows {
                let digest = match genome {
                    Packed::Text(text) => genomes::wire_digest_of_json(&text),
                    Packed::Packed(id) => match known.get(&id) {
                        Some(d) => Ok(*d),
                        None => codecs
                            .genomes
                            .get(&self.conn, id)
                            .and_then(|g| g.wire_digest())
                            .inspect(|d| {
                                known.insert(id, *d);
                            }),
                    },
                }
                .with_context(|| format!("genome {}/{}", row.generation, row.index))?;
                out.push((digest, row.evaluation));
            }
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

    /// Simulated episodes that stopped early, over generations 0..=`last` (a cached
    /// individual, whose fitness was reused, is not an episode).
    pub fn early_stops(&self, last: u64) -> anyhow::Result<u64> {
        let n: i64 = self.conn.query_row(
            "SELECT COUNT(*) FROM individuals
             WHERE generation <= ?1 AND early_stopped <> 0 AND cached = 0",
            [last as i64],
            |r| r.get(0),
        )?;
        Ok(n as u64)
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

/// Whether `e` says the file system (or SQLite's size limit) is full.
fn disk_full(e: &anyhow::Error) -> bool {
    e.chain().any(|cause| {
        cause
            .downcast_ref::<rusqlite::Error>()
            .is_some_and(|e| e.sqlite_error_code() == Some(rusqlite::ErrorCode::DiskFull))
            || cause
                .downcast_ref::<std::io::Error>()
                .is_some_and(|e| e.kind() == std::io::ErrorKind::StorageFull)
    })
}

/// The error of opening a store that a running master holds: one master owns a run, and a
/// reader waits until it has stopped rather than read a generation half written. Its own type,
/// so that callers (the Python package) can tell it from a damaged or missing store.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InUse(String);

/// The error of a commit that found its file system full. It names the file system, and says
/// that nothing stored is lost: the generation's transaction was rolled back, so the store
/// holds every generation before it, and the run resumes from there once there is space. The
/// service stops on it rather than fail the experiment, which is not at fault.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct DiskFull(String);

fn full_disk(store: &Path, generation: u64, cause: anyhow::Error) -> anyhow::Error {
    let dir = store.parent().unwrap_or(store);
    let mount = mount_point(dir)
        .map(|m| format!(" (the file system mounted at {})", m.display()))
        .unwrap_or_default();
    let kept = match generation.checked_sub(1) {
        Some(last) => format!("generations 0 to {last} are stored and intact"),
        None => "nothing had been stored yet".to_string(),
    };
    anyhow::Error::new(DiskFull(format!(
        "the file system holding {}{mount} is full: generation {generation} was not stored, \
         {kept}; free space there, then resume (`modbots resume`, or start `modbots serve` \
         again) ({cause:#})",
        dir.display()
    )))
}

/// The mount point of the file system holding `dir`: the longest mount path in
/// `/proc/self/mounts` that contains it (None where that file is missing).
fn mount_point(dir: &Path) -> Option<PathBuf> {
    let dir = dir.canonicalize().ok()?;
    let mounts = std::fs::read_to_string("/proc/self/mounts").ok()?;
    mounts
        .lines()
        .filter_map(|line| line.split(' ').nth(1))
        // Spaces and other bytes in mount paths are octal escapes (\040).
        .map(|m| PathBuf::from(m.replace("\\040", " ")))
        .filter(|m| dir.starts_with(m))
        .max_by_key(|m| m.components().count())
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
        // A new file gets the store's page size, and keeps it when it is opened again.
        assert_eq!(count(&s, "PRAGMA page_size"), i64::from(PAGE_SIZE));
        drop(s);
        let again = RunStore::open(&path).expect("the lock is released when the owner closes");
        assert_eq!(count(&again, "PRAGMA page_size"), i64::from(PAGE_SIZE));
        assert_eq!(again.individuals(0).unwrap(), rows);
        again.close().unwrap();
        let r = RunStore::open_read_only(&path).unwrap();
        assert_eq!(count(&r, "PRAGMA page_size"), i64::from(PAGE_SIZE));
        assert_eq!(r.individuals(0).unwrap(), rows);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A scratch file for one test.
    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("modbots-store-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("run.sqlite")
    }

    /// An individual with a genome text, a parent and a mutation log.
    fn child(generation: u64, index: usize, genome: &str, parent: Option<usize>) -> IndividualRow {
        IndividualRow {
            genome: genome.into(),
            parent,
            mutations: parent.map(|p| format!("{{\"body\":{{\"visited\":{p}}}}}")),
            ..individual(generation, index, Some(1.0 + index as f64))
        }
    }

    /// A genome-like text: a long list of numbers, `changed` of them different from `seed`'s.
    fn text(seed: u64, changed: &[usize]) -> String {
        let numbers: Vec<String> = (0..400)
            .map(|i| {
                let v = (i as f64 * 0.7311 + seed as f64).sin();
                let v = if changed.contains(&i) {
                    v + 0.123456789
                } else {
                    v
                };
                format!("{v}")
            })
            .collect();
        format!("{{\"weights\":[{}]}}", numbers.join(","))
    }

    fn count(store: &RunStore, sql: &str) -> i64 {
        store.conn.query_row(sql, [], |r| r.get(0)).unwrap()
    }

    /// Each delta frame depends only on its text and its parent's (siblings and the order of
    /// the commit change nothing), a plain zstd decompressor given the parent's text as its
    /// dictionary reads it, and every text reads back exactly, in this generation and the next.
    #[test]
    fn delta_frames_depend_only_on_the_child_and_its_parent() {
        let path = scratch("siblings");
        let mut s = RunStore::open(&path).unwrap();
        let parents = vec![
            child(0, 0, &text(1, &[]), None),
            child(0, 1, &text(2, &[]), None),
        ];
        s.commit_generation(&stats(0), &parents).unwrap();
        let children = vec![
            child(1, 0, &text(1, &[3]), Some(0)),
            child(1, 1, &text(2, &[5, 9]), Some(1)),
            child(1, 2, &text(1, &[100, 200]), Some(0)),
            child(1, 3, &text(1, &[399]), Some(0)),
        ];
        s.commit_generation(&stats(1), &children).unwrap();
        let grandchildren = vec![
            child(2, 0, &text(1, &[3, 4]), Some(0)),
            child(2, 1, &text(1, &[100, 201]), Some(2)),
        ];
        s.commit_generation(&stats(2), &grandchildren).unwrap();
        assert_eq!(s.individuals(0).unwrap(), parents);
        assert_eq!(s.individuals(1).unwrap(), children);
        assert_eq!(s.individuals(2).unwrap(), grandchildren);
        // Each delta frame, made again for it alone, and read without the store.
        let frames: Vec<(Option<i64>, Vec<u8>, i64)> = s
            .conn
            .prepare("SELECT base, frame, id FROM genomes ORDER BY id")
            .unwrap()
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        let texts: std::collections::HashMap<i64, String> = frames
            .iter()
            .map(|&(_, _, id)| {
                let text = s.codecs.get_mut().genomes.get(&s.conn, id).unwrap().text();
                (id, text.unwrap())
            })
            .collect();
        let mut deltas = 0;
        for (base, frame, id) in &frames {
            let Some(base) = base else { continue };
            let alone = DeltaCompressor::new()
                .unwrap()
                .frame(texts[id].as_bytes(), texts[base].as_bytes())
                .unwrap();
            assert!(*frame == alone, "genome {id}'s frame differs");
            let mut plain =
                zstd::bulk::Decompressor::with_dictionary(texts[base].as_bytes()).unwrap();
            let read = plain.decompress(frame, texts[id].len()).unwrap();
            assert!(read == texts[id].as_bytes(), "genome {id} reads otherwise");
            deltas += 1;
        }
        assert_eq!(deltas, 6);
        s.close().unwrap();
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn genomes_are_stored_once_compressed_and_read_back_exactly() {
        let path = scratch("dedup");
        let mut s = RunStore::open(&path).unwrap();
        assert_eq!(s.schema_version(), SCHEMA_VERSION);
        let (a, b) = (text(1, &[]), text(2, &[]));
        let first = vec![
            child(0, 0, &a, None),
            child(0, 1, &b, None),
            child(0, 2, &a, None),
        ];
        s.commit_generation(&stats(0), &first).unwrap();
        assert_eq!(
            count(&s, "SELECT COUNT(*) FROM genomes"),
            2,
            "a repeated genome is stored once"
        );
        // A child identical to its parent stores nothing; a mutated one a small delta.
        let b2 = text(2, &[7, 300]);
        let second = vec![
            child(1, 0, &a, Some(0)),
            child(1, 1, &b2, Some(1)),
            child(1, 2, &b, Some(2)),
        ];
        s.commit_generation(&stats(1), &second).unwrap();
        assert_eq!(count(&s, "SELECT COUNT(*) FROM genomes"), 3);
        let (depth, frame): (i64, i64) = s
            .conn
            .query_row(
                "SELECT depth, length(frame) FROM genomes WHERE id = (SELECT MAX(id) FROM genomes)",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .unwrap();
        assert_eq!(depth, 1);
        assert!(
            frame < 200,
            "a two-number delta takes {frame} bytes of {}",
            b2.len()
        );
        assert_eq!(s.individuals(0).unwrap(), first);
        assert_eq!(s.individuals(1).unwrap(), second);
        s.close().unwrap();
        // Read back by a new reader, without the writer's texts.
        let r = RunStore::open_read_only(&path).unwrap();
        assert_eq!(r.individuals(1).unwrap(), second);
        assert_eq!(r.individual(1, 1).unwrap().unwrap(), second[1]);
        assert_eq!(r.generation_best(1).unwrap().unwrap(), second[2]);
        assert_eq!(r.all_individuals().unwrap(), [first, second].concat());
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn long_lineages_start_again_from_a_whole_frame_and_resumed_writers_find_their_parents() {
        let path = scratch("chain");
        let mut s = RunStore::open(&path).unwrap();
        let generations = genomes::MAX_DEPTH as u64 + 10;
        let mut written = Vec::new();
        for g in 0..generations {
            if g == 70 {
                // A resumed run: the parents come from the file.
                s.close().unwrap();
                s = RunStore::open(&path).unwrap();
            }
            let row = child(g, 0, &text(3, &[g as usize]), (g > 0).then_some(0));
            s.commit_generation(&stats(g), std::slice::from_ref(&row))
                .unwrap();
            written.push(row);
        }
        let depths: Vec<i64> = s
            .conn
            .prepare("SELECT depth FROM genomes ORDER BY id")
            .unwrap()
            .query_map([], |r| r.get(0))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        let max = genomes::MAX_DEPTH as i64;
        let expected: Vec<i64> = (0..generations as i64).map(|g| g % (max + 1)).collect();
        assert_eq!(depths, expected, "one chain, restarted after {max} deltas");
        s.close().unwrap();
        let r = RunStore::open_read_only(&path).unwrap();
        for g in [generations - 1, max as u64, 1, 0] {
            assert_eq!(
                r.individuals(g).unwrap(),
                vec![written[g as usize].clone()],
                "generation {g}"
            );
        }
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn a_failed_commit_leaves_no_genome_behind_and_no_stale_text() {
        let path = scratch("rollback");
        let mut s = RunStore::open(&path).unwrap();
        s.commit_generation(&stats(0), &[child(0, 0, &text(4, &[]), None)])
            .unwrap();
        // The second row repeats the first (so its text is looked up within the transaction);
        // the third breaks the schema's CHECK, and the whole generation is rolled back.
        let t = text(5, &[]);
        let mut bad = child(1, 2, &t, Some(0));
        bad.evaluation.status = Status::Failed { reason: "x".into() };
        let failing = vec![child(1, 0, &t, Some(0)), child(1, 1, &t, Some(0)), bad];
        assert!(s.commit_generation(&stats(1), &failing).is_err());
        assert_eq!(count(&s, "SELECT COUNT(*) FROM genomes"), 1);
        // The same ids now hold other texts, and they read back as those; the rolled-back
        // text is stored again, once for its two rows (its key is not remembered under the
        // id it had in the failed transaction).
        let good = vec![
            child(1, 0, &text(6, &[]), Some(0)),
            child(1, 1, &text(6, &[9]), Some(0)),
            child(1, 2, &t, Some(0)),
            child(1, 3, &t, Some(0)),
        ];
        s.commit_generation(&stats(1), &good).unwrap();
        assert_eq!(s.individuals(1).unwrap(), good);
        assert_eq!(count(&s, "SELECT COUNT(*) FROM genomes"), 4);
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    /// A writer that opens a store again finds the genomes stored before by their keys, which
    /// it reads from the table (it has no index on them), and a store written by an earlier
    /// build, which had the index, loses it when opened for writing, not when read.
    #[test]
    fn reopened_writers_store_each_genome_once_and_drop_the_old_key_index() {
        let index =
            "SELECT COUNT(*) FROM sqlite_master WHERE type = 'index' AND name = 'genomes_by_key'";
        let path = scratch("keys");
        let mut s = RunStore::open(&path).unwrap();
        let first = vec![
            child(0, 0, &text(4, &[]), None),
            child(0, 1, &text(5, &[]), None),
        ];
        s.commit_generation(&stats(0), &first).unwrap();
        assert_eq!(count(&s, index), 0);
        s.close().unwrap();
        // As the builds before 2026-12-25 made it.
        rusqlite::Connection::open(&path)
            .unwrap()
            .execute_batch("CREATE INDEX genomes_by_key ON genomes (key);")
            .unwrap();
        let reader = RunStore::open_read_only(&path).unwrap();
        assert_eq!(count(&reader, index), 1, "a reader changes nothing");
        reader.close().unwrap();
        let mut s = RunStore::open(&path).unwrap();
        assert_eq!(count(&s, index), 0);
        // Individual 0's text again, as the child of individual 1: no new row.
        let second = vec![child(1, 0, &text(4, &[]), Some(1))];
        s.commit_generation(&stats(1), &second).unwrap();
        assert_eq!(count(&s, "SELECT COUNT(*) FROM genomes"), 2);
        assert_eq!(s.individuals(1).unwrap(), second);
        s.close().unwrap();
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    /// Genomes of every controller, committed as the run loop does: stored as their wire
    /// bytes (a child as a small delta against its parent), read back as exactly the JSON the
    /// genome prints, and digested for the fitness cache as their wire bytes, also when a
    /// stored text is the parent (a migrated store's last generation).
    #[test]
    fn wire_genomes_read_back_as_their_json_and_digest_alike_in_either_encoding() {
        use modbots_common::body::InitialBody;
        use modbots_common::mutation::mutate;
        use modbots_common::presets::MutationRates;
        use modbots_common::rng::{Rng, Stream};
        use modbots_common::{ControllerKind, Genome};
        // Mutated until it differs: a child identical to its parent would share its row.
        let mutant = |g: &Genome, generation: u64, i: usize| {
            let mut rng = Rng::new(
                11,
                Stream::Mutation {
                    generation,
                    individual: i as u64,
                },
            );
            let mut child = g.clone();
            while child == *g {
                mutate(&mut child, &MutationRates::paper(g.kind()), &mut rng);
            }
            child
        };
        let path = scratch("wire");
        let mut s = RunStore::open(&path).unwrap();
        let parents: Vec<Genome> = ControllerKind::ALL
            .iter()
            .enumerate()
            .map(|(i, &kind)| {
                let mut rng = Rng::new(
                    11,
                    Stream::Initial {
                        individual: i as u64,
                    },
                );
                Genome::random(kind, &InitialBody::default(), &mut rng)
            })
            .collect();
        // Generation 0 as texts (as a migrated store holds them), generation 1 as wire bytes.
        let texts: Vec<IndividualRow> = parents
            .iter()
            .enumerate()
            .map(|(i, g)| child(0, i, &g.to_json(), None))
            .collect();
        s.commit_generation(&stats(0), &texts).unwrap();
        let children: Vec<Genome> = parents
            .iter()
            .enumerate()
            .map(|(i, g)| mutant(g, 1, i))
            .chain(parents.iter().cloned())
            .collect();
        let encoded: Vec<EncodedGenome> = children.iter().map(EncodedGenome::of).collect();
        let evaluation = individual(1, 0, Some(1.0)).evaluation;
        // A generation of `genomes`, genome i a child of `parent(i)`.
        fn generation<'a>(
            generation: u64,
            genomes: &'a [EncodedGenome],
            evaluation: &'a Evaluation,
            parent: impl Fn(usize) -> usize,
        ) -> Vec<NewIndividual<'a>> {
            genomes
                .iter()
                .enumerate()
                .map(|(i, genome)| NewIndividual {
                    generation,
                    index: i,
                    genome,
                    evaluation,
                    parent: Some(parent(i)),
                    mutations: None,
                    cached: false,
                })
                .collect()
        }
        let n = parents.len();
        s.commit(&stats(1), &generation(1, &encoded, &evaluation, |i| i % n))
            .unwrap();
        // Generation 2: children of wire parents are deltas.
        let grandchildren: Vec<EncodedGenome> = children[..parents.len()]
            .iter()
            .enumerate()
            .map(|(i, g)| EncodedGenome::of(&mutant(g, 2, i)))
            .collect();
        s.commit(
            &stats(2),
            &generation(2, &grandchildren, &evaluation, |i| i),
        )
        .unwrap();
        s.close().unwrap();

        let r = RunStore::open_read_only(&path).unwrap();
        for (i, g) in children.iter().enumerate() {
            assert_eq!(r.individual(1, i).unwrap().unwrap().genome, g.to_json());
        }
        // The wire children of text parents are whole frames; their children are deltas.
        let frames: Vec<(i64, Option<i64>, i64, i64)> = r
            .conn
            .prepare("SELECT encoding, base, length, length(frame) FROM genomes ORDER BY id")
            .unwrap()
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert!(frames[..n].iter().all(|f| f.0 == 0 && f.1.is_none()));
        // The parents repeated in generation 1 are new rows: their wire bytes are not the
        // stored texts.
        assert_eq!(frames.len(), 4 * n);
        assert!(frames[n..].iter().all(|f| f.0 == 1));
        assert!(frames[n..3 * n].iter().all(|f| f.1.is_none()));
        for f in &frames[3 * n..] {
            assert!(f.1.is_some(), "{f:?}");
        }
        let centralized = ControllerKind::ALL
            .iter()
            .position(|&k| k == ControllerKind::Centralized)
            .unwrap();
        let wire = frames[2 * n + centralized].2;
        assert!(
            wire * 4 < parents[centralized].to_json().len() as i64,
            "a centralized genome's wire bytes ({wire}) against its text"
        );
        let delta = frames[3 * n + centralized].3;
        assert!(delta * 4 < wire, "a delta of {delta} bytes for {wire}");
        // The cache's digests: the wire bytes' digest whatever the encoding.
        let digests = r.evaluated_digests().unwrap();
        let expected: Vec<GenomeDigest> = parents
            .iter()
            .map(EncodedGenome::of)
            .chain(encoded.iter().cloned())
            .chain(grandchildren.iter().cloned())
            .map(|e| e.digest())
            .collect();
        assert_eq!(
            digests.iter().map(|d| d.0).collect::<Vec<_>>(),
            expected,
            "digests of texts and of wire bytes"
        );
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn a_version_1_store_is_read_as_it_is_and_migrated_with_the_same_contents() {
        let path = scratch("migrate");
        {
            let c = Connection::open(&path).unwrap();
            c.execute_batch(VERSION_1).unwrap();
            c.execute_batch("INSERT INTO meta VALUES ('schema_version', '1');")
                .unwrap();
            for g in 0..3u64 {
                c.execute(
                    "INSERT INTO generations VALUES (?1, 1, 1, 1, 1, 1, 0, 0, 1, 1, 2, 0, 0, 0.1, 'now')",
                    [g as i64],
                )
                .unwrap();
                for i in 0..2usize {
                    let r = child(g, i, &text(g * 2 + i as u64, &[]), (g > 0).then_some(1 - i));
                    c.execute(
                        "INSERT INTO individuals VALUES (?1, ?2, ?3, 'ok', ?4, NULL, '[0]', 1, 1, ?5, ?6, 0, 22.0, 0)",
                        params![g as i64, i as i64, r.genome, r.evaluation.fitness, r.parent.map(|p| p as i64), r.mutations],
                    )
                    .unwrap();
                }
            }
        }
        let before = std::fs::read(&path).unwrap();
        let r = RunStore::open_read_only(&path).unwrap();
        assert_eq!(r.schema_version(), 1);
        let rows = r.all_individuals().unwrap();
        assert_eq!(rows.len(), 6);
        assert_eq!(rows[3], child(1, 1, &text(3, &[]), Some(0)));
        r.close().unwrap();
        assert_eq!(
            std::fs::read(&path).unwrap(),
            before,
            "reading changed the store"
        );

        let mut w = RunStore::open(&path).unwrap();
        assert_eq!(w.schema_version(), 3);
        assert_eq!(w.all_individuals().unwrap(), rows);
        // A file written already keeps its page size (SQLite's default here).
        assert_eq!(count(&w, "PRAGMA page_size"), 4096);
        assert_eq!(w.meta("schema_version").unwrap().as_deref(), Some("3"));
        assert_eq!(
            count(&w, "SELECT COUNT(*) FROM genomes WHERE base IS NOT NULL"),
            4
        );
        // The migrated run goes on: its last generation is the next one's parents.
        let next = vec![
            child(3, 0, &text(5, &[1]), Some(1)),
            child(3, 1, &text(4, &[]), Some(0)),
        ];
        w.commit_generation(&stats(3), &next).unwrap();
        w.close().unwrap();
        let r = RunStore::open_read_only(&path).unwrap();
        assert_eq!(r.all_individuals().unwrap(), [rows, next].concat());
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }
}
