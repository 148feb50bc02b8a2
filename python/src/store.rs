//! `RunStore`: a run directory opened read-only, as `modbots export` and `modbots replay` open
//! it. Nothing is written and no lock is kept; a store that a running master holds raises
//! `StoreInUseError`. Tables come back as named columns (those of `modbots export`, from the
//! master's own [`modbots_master::export`] records), which `modbots.Run` turns into DataFrames.

use crate::errors::{genome_error, runtime, store_error};
use crate::evaluate::PyEvaluation;
use crate::genome::PyGenome;
use modbots_common::Genome;
use modbots_master::export::{GenerationRecord, IndividualRecord};
use modbots_master::store::{IndividualRow, RunStore, STORE_FILE};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;
use std::sync::Mutex;

/// A run store opened read-only.
#[pyclass(module = "modbots", name = "RunStore", frozen)]
pub struct PyRunStore {
    /// None once closed. A mutex because SQLite connections are not shared between threads.
    store: Mutex<Option<RunStore>>,
    directory: PathBuf,
}

impl PyRunStore {
    /// Runs `f` on the open store without the GIL.
    fn with<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&RunStore) -> anyhow::Result<T> + Send,
    ) -> PyResult<T> {
        py.detach(|| {
            let guard = self
                .store
                .lock()
                .expect("the store's lock is never poisoned");
            match guard.as_ref() {
                Some(store) => f(store).map_err(store_error),
                None => Err(crate::errors::StoreError::new_err(format!(
                    "the store of {} is closed",
                    self.directory.display()
                ))),
            }
        })
    }
}

/// A stored individual as Python gets it: (generation, index, genome, evaluation).
type Individual = (u64, usize, PyGenome, PyEvaluation);

fn individual(py: Python<'_>, row: IndividualRow) -> PyResult<Individual> {
    let genome = Genome::from_json(&row.genome).map_err(|e| genome_error(py, &e, None))?;
    Ok((
        row.generation,
        row.index,
        PyGenome { genome },
        row.evaluation.into(),
    ))
}

#[pymethods]
impl PyRunStore {
    /// Opens the run in `directory` (the directory holding `run.sqlite`) for reading.
    #[new]
    fn open(py: Python<'_>, directory: PathBuf) -> PyResult<PyRunStore> {
        let path = directory.join(STORE_FILE);
        if !path.exists() {
            return Err(crate::errors::StoreError::new_err(format!(
                "{} holds no run ({STORE_FILE} is missing)",
                directory.display()
            )));
        }
        let store = py
            .detach(|| RunStore::open_read_only(&path))
            .map_err(store_error)?;
        Ok(PyRunStore {
            store: Mutex::new(Some(store)),
            directory,
        })
    }

    /// The run directory.
    #[getter]
    fn directory(&self) -> PathBuf {
        self.directory.clone()
    }

    /// The experiment configuration as JSON text (every field resolved).
    fn config_json(&self, py: Python<'_>) -> PyResult<String> {
        let config = self.with(py, |s| s.config())?;
        serde_json::to_string(&config).map_err(|e| runtime(e.into()))
    }

    /// The experiment configuration as the TOML `modbots run --config` reads.
    fn config_toml(&self, py: Python<'_>) -> PyResult<String> {
        Ok(self.with(py, |s| s.config())?.to_toml())
    }

    /// A value of the store's `meta` table (e.g. "outcome", "engine", "code_version").
    fn meta(&self, py: Python<'_>, key: &str) -> PyResult<Option<String>> {
        let key = key.to_string();
        self.with(py, move |s| s.meta(&key))
    }

    /// The last committed generation (None before generation 0 is committed).
    fn last_generation(&self, py: Python<'_>) -> PyResult<Option<u64>> {
        self.with(py, |s| s.last_generation())
    }

    /// The columns of `generations.csv`, one row per committed generation.
    fn generations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let rows = self.with(py, |s| s.generations())?;
        let records: Vec<GenerationRecord> = rows.iter().map(GenerationRecord::from).collect();
        generation_columns(py, &records)
    }

    /// The columns of `individuals.csv`: of one generation, or of every generation in order.
    /// Without `genomes`, the genome column is left out (a centralized run's genomes are some
    /// 57 KB each).
    #[pyo3(signature = (generation = None, genomes = true))]
    fn individuals<'py>(
        &self,
        py: Python<'py>,
        generation: Option<u64>,
        genomes: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let rows = self.with(py, move |s| match generation {
            Some(g) => s.individuals(g),
            None => s.all_individuals(),
        })?;
        let records: Vec<IndividualRecord> = rows.iter().map(IndividualRecord::from).collect();
        individual_columns(py, &records, genomes)
    }

    /// One stored individual as (generation, index, genome, evaluation), or None.
    fn individual(
        &self,
        py: Python<'_>,
        generation: u64,
        index: usize,
    ) -> PyResult<Option<Individual>> {
        self.with(py, move |s| s.individual(generation, index))?
            .map(|row| individual(py, row))
            .transpose()
    }

    /// The best individual of `generation` (highest fitness, lowest index among equals), or of
    /// the whole run when no generation is given (the last generation's best so far), as
    /// (generation, index, genome, evaluation); None if every evaluation failed.
    #[pyo3(signature = (generation = None))]
    fn best(&self, py: Python<'_>, generation: Option<u64>) -> PyResult<Option<Individual>> {
        let row = self.with(py, move |s| match generation {
            Some(g) => s.generation_best(g),
            None => {
                let Some(last) = s.last_generation()? else {
                    return Ok(None);
                };
                match s.generation(last)?.and_then(|g| g.best_so_far) {
                    Some(b) => s.individual(b.generation, b.index),
                    None => Ok(None),
                }
            }
        })?;
        row.map(|row| individual(py, row)).transpose()
    }

    /// Closes the store (later calls raise `StoreError`).
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        let store = self
            .store
            .lock()
            .expect("the store's lock is never poisoned")
            .take();
        match store {
            Some(s) => py.detach(|| s.close()).map_err(store_error),
            None => Ok(()),
        }
    }
}

/// Generation records as named columns, in `generations.csv`'s order.
pub(crate) fn generation_columns<'py>(
    py: Python<'py>,
    records: &[GenerationRecord],
) -> PyResult<Bound<'py, PyDict>> {
    let n = records.len();
    let mut generation = Vec::with_capacity(n);
    let mut stats: [Vec<Option<f64>>; 5] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut best_so_far_generation = Vec::with_capacity(n);
    let mut best_so_far_index = Vec::with_capacity(n);
    let mut means: [Vec<f64>; 2] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut counts: [Vec<usize>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
    for r in records {
        // Exhaustive: a column added to the export must be added here too.
        let GenerationRecord {
            generation: g,
            max,
            mean,
            median,
            min,
            best_so_far,
            best_so_far_generation: bg,
            best_so_far_index: bi,
            mean_genome_modules,
            mean_expressed_modules,
            evaluations,
            cache_hits,
            failures,
        } = *r;
        generation.push(g);
        for (column, v) in stats.iter_mut().zip([max, mean, median, min, best_so_far]) {
            column.push(v);
        }
        best_so_far_generation.push(bg);
        best_so_far_index.push(bi);
        for (column, v) in means
            .iter_mut()
            .zip([mean_genome_modules, mean_expressed_modules])
        {
            column.push(v);
        }
        for (column, v) in counts.iter_mut().zip([evaluations, cache_hits, failures]) {
            column.push(v);
        }
    }
    let [max, mean, median, min, best_so_far] = stats;
    let [mean_genome_modules, mean_expressed_modules] = means;
    let [evaluations, cache_hits, failures] = counts;
    let d = PyDict::new(py);
    d.set_item("generation", PyList::new(py, generation)?)?;
    for (name, column) in [
        ("max", max),
        ("mean", mean),
        ("median", median),
        ("min", min),
        ("best_so_far", best_so_far),
    ] {
        d.set_item(name, PyList::new(py, column)?)?;
    }
    d.set_item(
        "best_so_far_generation",
        PyList::new(py, best_so_far_generation)?,
    )?;
    d.set_item("best_so_far_index", PyList::new(py, best_so_far_index)?)?;
    d.set_item("mean_genome_modules", PyList::new(py, mean_genome_modules)?)?;
    d.set_item(
        "mean_expressed_modules",
        PyList::new(py, mean_expressed_modules)?,
    )?;
    for (name, column) in [
        ("evaluations", evaluations),
        ("cache_hits", cache_hits),
        ("failures", failures),
    ] {
        d.set_item(name, PyList::new(py, column)?)?;
    }
    Ok(d)
}

fn individual_columns<'py>(
    py: Python<'py>,
    records: &[IndividualRecord],
    genomes: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let n = records.len();
    let mut generation = Vec::with_capacity(n);
    let mut index = Vec::with_capacity(n);
    let mut status = Vec::with_capacity(n);
    let mut fitness = Vec::with_capacity(n);
    let mut error = Vec::with_capacity(n);
    let mut expressed_count = Vec::with_capacity(n);
    let mut genome_modules = Vec::with_capacity(n);
    let mut expressed = Vec::with_capacity(n);
    let mut parent = Vec::with_capacity(n);
    let mut early_stopped = Vec::with_capacity(n);
    let mut stop_time = Vec::with_capacity(n);
    let mut cached = Vec::with_capacity(n);
    let mut genome = Vec::with_capacity(if genomes { n } else { 0 });
    for r in records {
        let IndividualRecord {
            generation: g,
            index: i,
            status: s,
            fitness: f,
            error: e,
            expressed_count: ec,
            genome_modules: gm,
            expressed: x,
            parent: p,
            early_stopped: es,
            stop_time: st,
            cached: c,
            genome: text,
        } = r;
        generation.push(*g);
        index.push(*i);
        status.push(*s);
        fitness.push(*f);
        error.push(*e);
        expressed_count.push(*ec);
        genome_modules.push(*gm);
        expressed.push(x.as_str());
        parent.push(*p);
        early_stopped.push(*es);
        stop_time.push(*st);
        cached.push(*c);
        if genomes {
            genome.push(*text);
        }
    }
    let d = PyDict::new(py);
    d.set_item("generation", PyList::new(py, generation)?)?;
    d.set_item("index", PyList::new(py, index)?)?;
    d.set_item("status", PyList::new(py, status)?)?;
    d.set_item("fitness", PyList::new(py, fitness)?)?;
    d.set_item("error", PyList::new(py, error)?)?;
    d.set_item("expressed_count", PyList::new(py, expressed_count)?)?;
    d.set_item("genome_modules", PyList::new(py, genome_modules)?)?;
    d.set_item("expressed", PyList::new(py, expressed)?)?;
    d.set_item("parent", PyList::new(py, parent)?)?;
    d.set_item("early_stopped", PyList::new(py, early_stopped)?)?;
    d.set_item("stop_time", PyList::new(py, stop_time)?)?;
    d.set_item("cached", PyList::new(py, cached)?)?;
    if genomes {
        d.set_item("genome", PyList::new(py, genome)?)?;
    }
    Ok(d)
}
