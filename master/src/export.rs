//! A run's tables as `modbots export` writes them: one record type per table, whose fields are
//! the columns in order, built from the store's rows in one place. The CSV writer and the Python
//! package (which turns the records into DataFrames) both read these, so a column cannot be
//! added to one and forgotten in the other. `docs/python.md` lists the columns.

use crate::store::{FitnessStats, GenerationRow, IndividualRow, RunStore};
use crate::table::CsvFile;
use anyhow::Context;
use modbots_common::Evaluation;
use modbots_common::float_text::{full, full_opt};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A row of `generations.csv`: the result columns only (wall times stay in the store). The
/// field order is the column order.
#[derive(Serialize, Default)]
pub struct GenerationRecord {
    /// Generation number, 0 for the initial population.
    pub generation: u64,
    /// Largest fitness (none when every evaluation of the generation failed).
    #[serde(serialize_with = "full_opt")]
    pub max: Option<f64>,
    /// Mean fitness of the evaluations that did not fail.
    #[serde(serialize_with = "full_opt")]
    pub mean: Option<f64>,
    /// Median fitness of the same.
    #[serde(serialize_with = "full_opt")]
    pub median: Option<f64>,
    /// Smallest fitness of the same.
    #[serde(serialize_with = "full_opt")]
    pub min: Option<f64>,
    /// Best fitness of this and every earlier generation.
    #[serde(serialize_with = "full_opt")]
    pub best_so_far: Option<f64>,
    /// The generation of that best individual.
    pub best_so_far_generation: Option<u64>,
    /// Its index in its generation.
    pub best_so_far_index: Option<usize>,
    /// Mean module count of the genomes.
    #[serde(serialize_with = "full")]
    pub mean_genome_modules: f64,
    /// Mean count of expressed modules (after pruning).
    #[serde(serialize_with = "full")]
    pub mean_expressed_modules: f64,
    /// Individuals evaluated or taken from the fitness cache.
    pub evaluations: usize,
    /// Of those, taken from the cache.
    pub cache_hits: usize,
    /// Failed evaluations.
    pub failures: usize,
}

impl From<&GenerationRow> for GenerationRecord {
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
        GenerationRecord {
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

/// A row of `individuals.csv` (the mutation log stays in the store). The field order is the
/// column order.
#[derive(Serialize, Default)]
pub struct IndividualRecord<'a> {
    /// Its generation.
    pub generation: u64,
    /// Its index in the generation (population order).
    pub index: usize,
    /// `ok` or `failed`.
    pub status: &'static str,
    /// Fitness, none exactly when failed.
    #[serde(serialize_with = "full_opt")]
    pub fitness: Option<f64>,
    /// Why it failed (empty when it did not).
    pub error: &'a str,
    /// Expressed modules (after pruning).
    pub expressed_count: usize,
    /// Modules of the genome.
    pub genome_modules: usize,
    /// The expressed modules' DFS indices, as a JSON list.
    pub expressed: String,
    /// The index of its parent in the previous generation (none in generation 0).
    pub parent: Option<usize>,
    /// 1 when the early-stop rule ended its episode.
    pub early_stopped: u8,
    /// Simulated time of the end observation, s.
    #[serde(serialize_with = "full")]
    pub stop_time: f64,
    /// 1 when its result came from the fitness cache.
    pub cached: u8,
    /// The genome, as JSON (`docs/genome.md`).
    pub genome: &'a str,
}

impl<'a> From<&'a IndividualRow> for IndividualRecord<'a> {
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
        IndividualRecord {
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

/// Writes `generations.csv` and `individuals.csv` of the store at `store` into `out` (created
/// if needed), in population order; returns the two paths.
pub fn write_csv(store: &Path, out: &Path) -> anyhow::Result<(PathBuf, PathBuf)> {
    let store = RunStore::open_read_only(store)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let (gens_path, inds_path) = (out.join("generations.csv"), out.join("individuals.csv"));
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
        gens.row(&GenerationRecord::from(&g))?;
        individuals
            .iter()
            .try_for_each(|r| inds.row(&IndividualRecord::from(r)))
    });
    // A read error says why the rows stopped; it comes first.
    drop(receive);
    reader.join().expect("the export's reader panicked")?;
    written?;
    gens.finish::<GenerationRecord>()?;
    inds.finish::<IndividualRecord>()?;
    Ok((gens_path, inds_path))
}
