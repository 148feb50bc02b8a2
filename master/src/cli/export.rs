//! `modbots export RUN --csv DIR`: a run's tables as CSV, in population order
//! ([`crate::export`] defines the columns).

use crate::store::STORE_FILE;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub(crate) struct ExportArgs {
    /// The run directory.
    run: PathBuf,
    /// Directory to write generations.csv and individuals.csv into.
    #[arg(long)]
    csv: PathBuf,
}

pub(crate) fn main(args: ExportArgs) -> anyhow::Result<ExitCode> {
    let path = args.run.join(STORE_FILE);
    if !path.exists() {
        eprintln!(
            "modbots: {} holds no run ({} is missing)",
            args.run.display(),
            STORE_FILE
        );
        return Ok(ExitCode::from(super::EXIT_INVALID));
    }
    let (gens_path, inds_path) = crate::export::write_csv(&path, &args.csv)?;
    eprintln!(
        "modbots: wrote {} and {}",
        gens_path.display(),
        inds_path.display()
    );
    Ok(ExitCode::SUCCESS)
}
