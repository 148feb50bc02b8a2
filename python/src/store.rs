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
        individual_columns(py, records, genomes)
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

/// `$records` (of type `$ty`) as a dict of named columns, one per field in field order (the
/// export's column order). The `let $ty { .. }` pattern names every field, so a field added to
/// the record and not listed here does not compile.
macro_rules! columns {
    ($py:expr, $records:expr, $ty:ident { $($field:ident),* $(,)? }) => {{
        let records = $records;
        $( let mut $field = Vec::with_capacity(records.len()); )*
        for r in records {
            let $ty { $($field: _),* } = r;
            $( $field.push(r.$field.clone()); )*
        }
        let d = PyDict::new($py);
        $( d.set_item(stringify!($field), PyList::new($py, $field)?)?; )*
        d
    }};
}

/// Generation records as named columns, in `generations.csv`'s order.
pub(crate) fn generation_columns<'py>(
    py: Python<'py>,
    records: &[GenerationRecord],
) -> PyResult<Bound<'py, PyDict>> {
    Ok(columns!(
        py,
        records,
        GenerationRecord {
            generation,
            max,
            mean,
            median,
            min,
            best_so_far,
            best_so_far_generation,
            best_so_far_index,
            mean_genome_modules,
            mean_expressed_modules,
            evaluations,
            cache_hits,
            failures,
        }
    ))
}

/// Individual records as named columns, in `individuals.csv`'s order; without `genomes`, the
/// genome column is left out (and its texts are not copied into Python).
fn individual_columns<'py>(
    py: Python<'py>,
    mut records: Vec<IndividualRecord>,
    genomes: bool,
) -> PyResult<Bound<'py, PyDict>> {
    if !genomes {
        for r in &mut records {
            r.genome = "";
        }
    }
    let d = columns!(
        py,
        &records,
        IndividualRecord {
            generation,
            index,
            status,
            fitness,
            error,
            expressed_count,
            genome_modules,
            expressed,
            parent,
            early_stopped,
            stop_time,
            cached,
            genome,
        }
    );
    if !genomes {
        d.del_item("genome")?;
    }
    Ok(d)
}
