//! `modbots export RUN --csv DIR`: a run's tables as CSV, in population order.

use crate::store::{FitnessStats, GenerationRow, IndividualRow, RunStore, STORE_FILE};
use crate::table::CsvFile;
use anyhow::Context;
use clap::Args;
use modbots_common::Evaluation;
use modbots_common::float_text::{full, full_opt};
use serde::Serialize;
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

/// A row of `generations.csv`: the result columns only (wall times stay in the store).
#[derive(Serialize, Default)]
struct GenerationCsv {
    generation: u64,
    #[serde(serialize_with = "full_opt")]
    max: Option<f64>,
    #[serde(serialize_with = "full_opt")]
    mean: Option<f64>,
    #[serde(serialize_with = "full_opt")]
    median: Option<f64>,
    #[serde(serialize_with = "full_opt")]
    min: Option<f64>,
    #[serde(serialize_with = "full_opt")]
    best_so_far: Option<f64>,
    best_so_far_generation: Option<u64>,
    best_so_far_index: Option<usize>,
    #[serde(serialize_with = "full")]
    mean_genome_modules: f64,
    #[serde(serialize_with = "full")]
    mean_expressed_modules: f64,
    evaluations: usize,
    cache_hits: usize,
    failures: usize,
}

impl From<&GenerationRow> for GenerationCsv {
    fn from(g: &GenerationRow) -> Self {
        let GenerationRow {
            generation,
            fitness,
            best_so_far,
            mean_genome_modules,
            mean_expressed_modules,
            evaluations,
            cache_hits,
            failures,
            wall_seconds: _,
        } = *g;
        let [max, mean, median, min] = FitnessStats::columns(fitness);
        GenerationCsv {
            generation,
            max,
            mean,
            median,
            min,
            best_so_far: best_so_far.map(|b| b.fitness),
            best_so_far_generation: best_so_far.map(|b| b.generation),
            best_so_far_index: best_so_far.map(|b| b.index),
            mean_genome_modules,
            mean_expressed_modules,
            evaluations,
            cache_hits,
            failures,
        }
    }
}

/// A row of `individuals.csv` (the mutation log stays in the store).
#[derive(Serialize, Default)]
struct IndividualCsv<'a> {
    generation: u64,
    index: usize,
    status: &'static str,
    #[serde(serialize_with = "full_opt")]
    fitness: Option<f64>,
    error: &'a str,
    expressed_count: usize,
    genome_modules: usize,
    expressed: String,
    parent: Option<usize>,
    early_stopped: u8,
    #[serde(serialize_with = "full")]
    stop_time: f64,
    cached: u8,
    genome: &'a str,
}

impl<'a> From<&'a IndividualRow> for IndividualCsv<'a> {
    fn from(r: &'a IndividualRow) -> Self {
        let IndividualRow {
            generation,
            index,
            genome,
            evaluation:
                Evaluation {
                    status,
                    fitness,
                    expressed,
                    genome_modules,
                    early_stopped,
                    stop_time,
                    sim_steps: _,
                },
            parent,
            mutations: _,
            cached,
        } = r;
        IndividualCsv {
            generation: *generation,
            index: *index,
            status: status.name(),
            fitness: *fitness,
            error: status.reason().unwrap_or(""),
            expressed_count: expressed.len(),
            genome_modules: *genome_modules,
            expressed: r.expressed_json(),
            parent: *parent,
            early_stopped: u8::from(*early_stopped),
            stop_time: *stop_time,
            cached: u8::from(*cached),
            genome,
        }
    }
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
    let store = RunStore::open_read_only(&path)?;
    std::fs::create_dir_all(&args.csv)
        .with_context(|| format!("cannot create {}", args.csv.display()))?;
    let (gens_path, inds_path) = (
        args.csv.join("generations.csv"),
        args.csv.join("individuals.csv"),
    );
    let (mut gens, mut inds) = (CsvFile::create(&gens_path)?, CsvFile::create(&inds_path)?);
    // Reading (decompressing genomes) and writing CSV (quoting them) take about as long as each
    // other: one thread reads the next generation while this one writes the last.
    let (send, receive) = std::sync::mpsc::sync_channel(2);
    let reader = std::thread::spawn(move || -> anyhow::Result<()> {
        for g in store.generations()? {
            let individuals = store.individuals(g.generation)?;
            if send.send((g, individuals)).is_err() {
                break;
            }
        }
        store.close()
    });
    let written = receive.iter().try_for_each(|(g, individuals)| {
        gens.row(&GenerationCsv::from(&g))?;
        individuals
            .iter()
            .try_for_each(|r| inds.row(&IndividualCsv::from(r)))
    });
    // A read error says why the rows stopped; it comes first.
    drop(receive);
    reader.join().expect("the export's reader panicked")?;
    written?;
    gens.finish::<GenerationCsv>()?;
    inds.finish::<IndividualCsv>()?;
    eprintln!(
        "modbots: wrote {} and {}",
        gens_path.display(),
        inds_path.display()
    );
    Ok(ExitCode::SUCCESS)
}
