//! The run register: `index.sqlite` beside the run directories (e.g. `runs/index.sqlite`).
//!
//! Every run started is listed with its outcome, so an analysis can account for unfinished and
//! failed runs instead of silently seeing only the ones that finished (a defect of the original,
//! §8 of the reference). Several masters may share one register: it uses an ordinary rollback
//! journal and waits for the lock.

use anyhow::Context;
use modbots_common::experiment::ExperimentConfig;
use rusqlite::{Connection, params};
use std::path::Path;

/// The register's file name, in the run directory's parent.
pub const REGISTER_FILE: &str = "index.sqlite";

fn open(run_dir: &Path) -> anyhow::Result<Connection> {
    let parent = run_dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let path = parent.join(REGISTER_FILE);
    let conn = Connection::open(&path)
        .with_context(|| format!("cannot open the run register {}", path.display()))?;
    conn.busy_timeout(std::time::Duration::from_secs(30))?;
    conn.execute_batch(
        "CREATE TABLE IF NOT EXISTS runs (
             dir TEXT PRIMARY KEY,
             controller TEXT NOT NULL, seed INTEGER NOT NULL, population INTEGER NOT NULL,
             generations INTEGER NOT NULL,
             outcome TEXT NOT NULL, last_generation INTEGER, best_fitness REAL,
             updated_unix INTEGER NOT NULL);",
    )
    .with_context(|| format!("cannot create the run register {}", path.display()))?;
    Ok(conn)
}

fn now() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64)
}

/// Records the state of the run in `run_dir`.
pub fn record(
    run_dir: &Path,
    config: &ExperimentConfig,
    outcome: &str,
    last_generation: Option<u64>,
    best: Option<f64>,
) -> anyhow::Result<()> {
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
            outcome,
            last_generation.map(|g| g as i64),
            best,
            now()
        ],
    )?;
    Ok(())
}
