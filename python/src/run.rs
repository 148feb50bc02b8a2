//! `run` and `resume`: the GA in this process, on threads, into a run directory that the command
//! line, the reports and `modbots.Run` read. It is `modbots run --threads N` and
//! `modbots resume --threads N` (the same configuration rules, refusals, store and run index),
//! with a Python callback instead of the progress line, and Ctrl-C stopping it as the command
//! line stops on SIGINT: the generation in flight is dropped, the store is marked interrupted
//! and closed, and `KeyboardInterrupt` is raised; `resume` continues it exactly.

use crate::errors::{config_text, runtime, store_error, value};
use crate::signals::{Progress, run_interruptible};
use crate::store::generation_columns;
use modbots_common::ControllerKind;
use modbots_common::experiment::{ExperimentConfig, Overrides};
use modbots_master::RunSummary;
use modbots_master::export::GenerationRecord;
use modbots_master::run::{refuse_new, run_registered};
use modbots_master::scheduler::Threads;
use modbots_master::stop::Stop;
use modbots_master::store::{STORE_FILE, stored_run};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::{Path, PathBuf};

/// What Python gets back: the `RunSummary` fields.
fn summary<'py>(py: Python<'py>, s: &RunSummary) -> PyResult<Bound<'py, PyDict>> {
    let RunSummary {
        store,
        generations_run,
        resumed_after,
        best,
        finished_before,
    } = s;
    let d = PyDict::new(py);
    d.set_item("store", store)?;
    d.set_item("generations_run", generations_run)?;
    d.set_item("resumed_after", resumed_after)?;
    d.set_item("best", best.map(|b| (b.generation, b.index, b.fitness)))?;
    d.set_item("finished_before", finished_before)?;
    Ok(d)
}

/// Runs `config` in `dir` on `threads` threads, calling `progress` (if any) with each
/// committed generation's row of `generations.csv`, as a dict.
fn execute<'py>(
    py: Python<'py>,
    config: ExperimentConfig,
    dir: &Path,
    threads: Option<usize>,
    progress: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let threads = match threads {
        Some(0) => return Err(value("threads must be at least 1")),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let evaluator = Threads::new(threads);
    let stop = Stop::new();
    let report = |py: Python<'_>, record: GenerationRecord| -> PyResult<()> {
        let Some(callback) = &progress else {
            return Ok(());
        };
        let columns = generation_columns(py, std::slice::from_ref(&record))?;
        let row = PyDict::new(py);
        for (k, v) in columns.iter() {
            row.set_item(k, v.get_item(0)?)?;
        }
        callback.call1((row,))?;
        Ok(())
    };
    let result = run_interruptible(
        py,
        |progress: &Progress<_, GenerationRecord>| {
            run_registered(config, dir, &evaluator, &stop, |g, _| {
                progress.report(GenerationRecord::from(g));
            })
        },
        || stop.request(),
        report,
    )?;
    match result {
        Ok(s) => summary(py, &s),
        Err(e) if e.is::<modbots_master::store::DiskFull>() => {
            Err(pyo3::exceptions::PyOSError::new_err(format!("{e:#}")))
        }
        Err(e) if e.is::<modbots_master::store::InUse>() => Err(store_error(e)),
        Err(e) => Err(runtime(e)),
    }
}

/// The configuration: a TOML document (text) or a file (a path), else the paper's experiment;
/// then the overrides, as `modbots run --config F --controller C --seed S ...` resolves them.
fn resolve(
    config: Option<&Bound<'_, PyAny>>,
    controller: Option<&str>,
    overrides: Overrides,
) -> PyResult<ExperimentConfig> {
    let controller: Option<ControllerKind> =
        controller.map(crate::genome::controller_kind).transpose()?;
    let resolved = match config.map(config_text).transpose()? {
        None => ExperimentConfig::paper(controller.unwrap_or(ControllerKind::Sine), 1),
        Some((text, file)) => ExperimentConfig::from_toml_with_controller(&text, controller)
            .map_err(|e| match file {
                Some(path) => value(format!("{}: {e}", path.display())),
                None => value(e),
            })?,
    };
    resolved.with_overrides(overrides).map_err(value)
}

/// Runs a new experiment into `directory`, in this process on `threads` threads (default: the
/// machine's cores), as `modbots run --threads N --out DIRECTORY` does.
///
/// `config` is TOML text or a path to a TOML file (omitted fields take the paper's values), or
/// None for the paper's experiment; `controller`, `seed`, `generations` and `population` override
/// it as the flags do. `progress(row)` is called after every committed generation with its row
/// of `generations.csv` as a dict; an exception it raises stops the run (as Ctrl-C does) and
/// propagates. A directory that already holds a run is refused (`resume` continues it).
/// Returns the summary: store, generations_run, resumed_after, best (generation, index,
/// fitness) and finished_before.
#[pyfunction]
#[pyo3(signature = (directory, config = None, *, controller = None, seed = None, generations = None, population = None, threads = None, progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn run<'py>(
    py: Python<'py>,
    directory: PathBuf,
    config: Option<&Bound<'py, PyAny>>,
    controller: Option<&str>,
    seed: Option<u64>,
    generations: Option<u64>,
    population: Option<usize>,
    threads: Option<usize>,
    progress: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let overrides = Overrides {
        seed,
        generations,
        population,
    };
    let config = resolve(config, controller, overrides)?;
    let resume = format!("modbots.resume({:?})", directory.display().to_string());
    if let Some(why) = py
        .detach(|| refuse_new(&directory, &config, &resume, "directory"))
        .map_err(store_error)?
    {
        return Err(value(why));
    }
    execute(py, config, &directory, threads, progress)
}

/// Continues the run in `directory` (interrupted, or finished and extended to `generations`),
/// as `modbots resume --threads N` does: its results are those of a run never interrupted.
#[pyfunction]
#[pyo3(signature = (directory, *, generations = None, threads = None, progress = None))]
pub fn resume<'py>(
    py: Python<'py>,
    directory: PathBuf,
    generations: Option<u64>,
    threads: Option<usize>,
    progress: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let stored = py
        .detach(|| stored_run(&directory))
        .map_err(store_error)?
        .ok_or_else(|| {
            value(format!(
                "{} holds no run to resume (no committed generation in {STORE_FILE})",
                directory.display()
            ))
        })?;
    let config = stored
        .config
        .with_overrides(Overrides {
            generations,
            ..Overrides::default()
        })
        .map_err(value)?;
    execute(py, config, &directory, threads, progress)
}
