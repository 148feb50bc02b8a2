//! `modbots export RUN --csv DIR`: a run's tables as CSV, in population order.

use crate::run::STORE_FILE;
use crate::store::Store;
use anyhow::Context;
use clap::Args;
use std::fmt::Write as _;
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

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:?}"))
}

use super::csv_field as field;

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
    let store = Store::open_read_only(&path)?;
    let last = store.last_generation()?;
    std::fs::create_dir_all(&args.csv)
        .with_context(|| format!("cannot create {}", args.csv.display()))?;
    // Result columns only: wall times stay in the store.
    let mut gens = String::from(
        "generation,max,mean,median,min,best_so_far,best_so_far_generation,best_so_far_index,mean_genome_modules,mean_expressed_modules,evaluations,cache_hits,failures\n",
    );
    let mut inds = String::from(
        "generation,index,status,fitness,error,expressed_count,genome_modules,expressed,parent,early_stopped,stop_time,cached,genome\n",
    );
    for g in 0..last.map_or(0, |l| l + 1) {
        let s = store.generation(g)?.context("missing generation")?;
        let (bg, bi) = s
            .best_so_far_at
            .map_or((String::new(), String::new()), |(g, i)| {
                (g.to_string(), i.to_string())
            });
        writeln!(
            gens,
            "{},{},{},{},{},{},{bg},{bi},{:?},{:?},{},{},{}",
            s.generation,
            opt(s.max),
            opt(s.mean),
            opt(s.median),
            opt(s.min),
            opt(s.best_so_far),
            s.mean_genome_modules,
            s.mean_expressed_modules,
            s.evaluations,
            s.cache_hits,
            s.failures
        )?;
        for r in store.individuals(g)? {
            writeln!(
                inds,
                "{},{},{},{},{},{},{},{},{},{},{:?},{},{}",
                r.generation,
                r.index,
                r.status,
                opt(r.fitness),
                field(r.error.as_deref().unwrap_or("")),
                r.expressed_count,
                r.genome_modules,
                field(&r.expressed),
                r.parent.map_or(String::new(), |p| p.to_string()),
                u8::from(r.early_stopped),
                r.stop_time,
                u8::from(r.cached),
                field(&r.genome)
            )?;
        }
    }
    store.close()?;
    for (name, text) in [("generations.csv", gens), ("individuals.csv", inds)] {
        let p = args.csv.join(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
    }
    eprintln!(
        "modbots: wrote {} and {}",
        args.csv.join("generations.csv").display(),
        args.csv.join("individuals.csv").display()
    );
    Ok(ExitCode::SUCCESS)
}
