//! `modbots migrate RUN...`: brings run stores written by older builds to this build's schema.
//!
//! `run`, `resume` and `serve` migrate a store when they open it to write; this does it without
//! running anything, e.g. to shrink a campaign's finished runs (`docs/store.md`).

use crate::store::{RunStore, SCHEMA_VERSION, STORE_FILE};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub(crate) struct MigrateArgs {
    /// Run directories, each holding a run.sqlite.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
}

pub(crate) fn main(args: MigrateArgs) -> anyhow::Result<ExitCode> {
    // Every directory is checked before any store is touched.
    for dir in &args.runs {
        if !dir.join(STORE_FILE).exists() {
            eprintln!(
                "modbots: {} holds no run ({STORE_FILE} is missing); nothing was migrated",
                dir.display()
            );
            return Ok(ExitCode::from(super::EXIT_INVALID));
        }
    }
    for dir in &args.runs {
        let path = dir.join(STORE_FILE);
        let bytes = || std::fs::metadata(&path).map(|m| m.len());
        let before = bytes().with_context(|| format!("cannot read {}", path.display()))?;
        let from = {
            let store = RunStore::open_read_only(&path)?;
            let v = store.schema_version();
            store.close()?;
            v
        };
        if from == SCHEMA_VERSION {
            eprintln!(
                "modbots: {} is at schema version {from} already; left as it is",
                dir.display()
            );
            continue;
        }
        RunStore::open(&path)?.close()?;
        let after = bytes().with_context(|| format!("cannot read {}", path.display()))?;
        eprintln!(
            "modbots: {}: schema version {from} to {SCHEMA_VERSION}, {before} bytes to {after} ({:.1} %)",
            dir.display(),
            100.0 * after as f64 / before.max(1) as f64
        );
    }
    Ok(ExitCode::SUCCESS)
}
