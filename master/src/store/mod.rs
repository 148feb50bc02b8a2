//! The master's three SQLite files, behind one module and one schema-migration path
//! ([`migrate`]):
//!
//! * the **run store** (`run.sqlite`, one per run directory): a run's configuration, every
//!   committed generation's statistics and individuals ([`RunStore`], `docs/store.md`);
//! * the **run index** (`index.sqlite` beside the run directories): every run started and how it
//!   stands ([`run_index`]);
//! * the **experiment table** (`experiments.sqlite` in a service's data directory): what was
//!   submitted to `modbots serve` and its state ([`ExperimentTable`]).
//!
//! The store knows nothing of the GA, the scheduler or the service; they use it.

mod experiments;
mod genomes;
mod migrate;
mod mutation_logs;
pub mod run_index;
mod run_store;

pub use experiments::{
    EXPERIMENT_ID_PREFIX, EXPERIMENT_TABLE_FILE, ExperimentRow, ExperimentState, ExperimentTable,
};
pub use genomes::{EncodedGenome, GenomeDigest};
pub use run_index::{RUN_INDEX_FILE, RunEntry};
pub use run_store::{
    Best, DiskFull, FitnessStats, GenerationRow, InUse, IndividualRow, NewIndividual, Outcome,
    RunStore, SCHEMA_VERSION, STORE_FILE, StoredRun,
};

/// Seconds since the Unix epoch: the stores' `*_unix` times.
pub fn unix_now() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64)
}

/// The run stored in `dir`, if any (None for a missing store or one with nothing committed).
pub fn stored_run(dir: &std::path::Path) -> anyhow::Result<Option<StoredRun>> {
    let path = dir.join(STORE_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let store = RunStore::open(&path)?;
    let stored = store.stored_run()?;
    store.close()?;
    Ok(stored)
}
