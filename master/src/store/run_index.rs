//! The run index: `index.sqlite` beside the run directories (e.g. `runs/index.sqlite`), table
//! `runs`, one row per run directory.
//!
//! Every run started is listed with its outcome, so an analysis can account for unfinished and
//! failed runs instead of silently seeing only the ones that finished (a defect of the original,
//! `docs/reference.md` §8). Several masters may share one index: it uses an ordinary rollback
//! journal and waits for the lock.

use super::migrate::{self, Migration, Schema, has_table};
use super::run_store::Outcome;
use anyhow::Context;
use modbots_common::experiment::ExperimentConfig;
use rusqlite::{Connection, params};
use std::path::Path;

/// The index's file name, in the run directory's parent.
pub const RUN_INDEX_FILE: &str = "index.sqlite";

const SCHEMA: Schema = Schema {
    kind: "run index",
    migrations: &[Migration::Sql(
        "CREATE TABLE IF NOT EXISTS runs (
             dir TEXT PRIMARY KEY,
             controller TEXT NOT NULL, seed INTEGER NOT NULL, population INTEGER NOT NULL,
             generations INTEGER NOT NULL,
             outcome TEXT NOT NULL, last_generation INTEGER, best_fitness REAL,
             updated_unix INTEGER NOT NULL);",
    )],
    legacy: |c| Ok(has_table(c, "runs")?.then_some(1)),
};

/// One row of the index: how a run stands.
#[derive(Debug, Clone, PartialEq)]
pub struct RunEntry<'a> {
    /// The run's configuration.
    pub config: &'a ExperimentConfig,
    /// How it stands.
    pub outcome: Outcome,
    /// Its last committed generation, if known.
    pub last_generation: Option<u64>,
    /// Its best fitness, if known.
    pub best_fitness: Option<f64>,
}

fn open(run_dir: &Path) -> anyhow::Result<Connection> {
    let parent = run_dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let path = parent.join(RUN_INDEX_FILE);
    let mut conn = Connection::open(&path)
        .with_context(|| format!("cannot open the run index {}", path.display()))?;
    conn.busy_timeout(std::time::Duration::from_secs(30))?;
    migrate::migrate(&mut conn, &SCHEMA)
        .with_context(|| format!("the run index {}", path.display()))?;
    Ok(conn)
}

/// Records how the run in `run_dir` stands.
pub fn record(run_dir: &Path, entry: &RunEntry) -> anyhow::Result<()> {
    let RunEntry {
        config,
        outcome,
        last_generation,
        best_fitness,
    } = entry;
    let conn = open(run_dir)?;
    let dir = std::fs::canonicalize(run_dir).unwrap_or_else(|_| run_dir.to_path_buf());
    conn.execute(
        "INSERT INTO runs VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)
         ON CONFLICT(dir) DO UPDATE SET controller = ?2, seed = ?3, population = ?4, generations = ?5,
             outcome = ?6, last_generation = ?7, best_fitness = ?8, updated_unix = ?9",
        params![
            dir.to_string_lossy(),
            config.controller.name(),
            config.seed as i64,
            config.population as i64,
            config.generations as i64,
            outcome.text(),
            last_generation.map(|g| g as i64),
            best_fitness,
            super::unix_now()
        ],
    )?;
    Ok(())
}
