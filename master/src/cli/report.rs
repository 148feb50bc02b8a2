//! `modbots report RUN... --out DIR [--include-unfinished] [--change-interval N]`: reads the
//! runs, sets unfinished ones aside unless asked, and hands the rest to [`crate::report`].

use crate::report::{Request, read_run, write};
use crate::store::STORE_FILE;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub(crate) struct ReportArgs {
    /// Run directories.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Directory to write the report into.
    #[arg(long)]
    out: PathBuf,
    /// Include runs that have not finished all their generations.
    #[arg(long)]
    include_unfinished: bool,
    /// Width in generations of the intervals the morphology changes are counted in (Fig. 10).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    change_interval: u64,
}

pub(crate) fn main(args: ReportArgs) -> anyhow::Result<ExitCode> {
    let mut runs = Vec::new();
    let mut unfinished = Vec::new();
    for dir in &args.runs {
        if !dir.join(STORE_FILE).exists() {
            eprintln!(
                "modbots: {} holds no run ({STORE_FILE} is missing)",
                dir.display()
            );
            return Ok(ExitCode::from(super::EXIT_INVALID));
        }
        let run = read_run(dir)?;
        if run.finished || args.include_unfinished {
            if !run.finished {
                unfinished.push(format!("{} (included)", run.dir.display()));
            }
            runs.push(run);
        } else {
            unfinished.push(format!(
                "{} (left out: generation {} of {})",
                run.dir.display(),
                run.last,
                run.config.generations
            ));
        }
    }
    let summary = write(
        Request {
            runs,
            unfinished,
            interval: args.change_interval,
        },
        &args.out,
    )?;
    println!("{summary}");
    Ok(ExitCode::SUCCESS)
}
