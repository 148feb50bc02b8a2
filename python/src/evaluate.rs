//! Evaluation from Python: `evaluate` (many genomes on N threads, without the GIL), `trace`'s
//! columns, and `write_gltf`. Every result is the worker's own: the same function
//! `modbots-worker eval` calls, so results are equal to its output bit for bit.

use crate::errors::{runtime, value};
use crate::genome::{PyGenome, genomes_of};
use crate::settings::{PySettings, or_default};
use crate::signals::{Progress, run_interruptible};
use modbots_common::{Evaluation, Genome};
use modbots_master::scheduler::Threads;
use modbots_master::stop::Stop;
use modbots_worker::episode::{Probes, TraceRow, evaluate_with};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;

/// The result of one evaluation, as `modbots-worker eval` prints it.
#[pyclass(module = "modbots", name = "Evaluation", frozen, eq, get_all)]
#[derive(Clone, PartialEq)]
pub struct PyEvaluation {
    /// "ok", or "failed" when the health guard ended the episode (then `error` says why).
    status: &'static str,
    /// Planar distance travelled; None exactly when failed.
    fitness: Option<f64>,
    /// Why the evaluation failed (None when it did not).
    error: Option<String>,
    /// DFS indices of the expressed modules, ascending.
    expressed: Vec<usize>,
    /// Number of expressed modules.
    expressed_modules: usize,
    /// Number of modules in the genome.
    genome_modules: usize,
    /// Whether the early-stop rule ended the episode.
    early_stopped: bool,
    /// Simulated time of the end observation, s (22.0 for a full paper episode).
    stop_time: f64,
    /// Physics steps simulated.
    sim_steps: Option<u64>,
}

impl From<Evaluation> for PyEvaluation {
    fn from(e: Evaluation) -> Self {
        let Evaluation {
            status,
            fitness,
            expressed,
            genome_modules,
            early_stopped,
            stop_time,
            sim_steps,
        } = e;
        PyEvaluation {
            status: status.name(),
            fitness,
            error: status.reason().map(str::to_string),
            expressed_modules: expressed.len(),
            expressed,
            genome_modules,
            early_stopped,
            stop_time,
            sim_steps,
        }
    }
}

#[pymethods]
impl PyEvaluation {
    /// The fields as a dict with `modbots-worker eval`'s keys (without its `wall_ms`).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let PyEvaluation {
            status,
            fitness,
            error,
            expressed,
            expressed_modules,
            genome_modules,
            early_stopped,
            stop_time,
            sim_steps,
        } = self;
        let d = PyDict::new(py);
        d.set_item("early_stopped", early_stopped)?;
        if let Some(error) = error {
            d.set_item("error", error)?;
        }
        d.set_item("expressed", expressed)?;
        d.set_item("expressed_modules", expressed_modules)?;
        d.set_item("fitness", fitness)?;
        d.set_item("genome_modules", genome_modules)?;
        d.set_item("sim_steps", sim_steps)?;
        d.set_item("status", status)?;
        d.set_item("stop_time", stop_time)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "<modbots.Evaluation {} fitness {} expressed {} of {} stop_time {}>",
            self.status,
            self.fitness.map_or("None".into(), |f| f.to_string()),
            self.expressed_modules,
            self.genome_modules,
            self.stop_time
        )
    }
}

/// Evaluates `genomes` (any iterable of `Genome`) with `settings` (default: the paper's) on
/// `threads` threads, without holding the GIL, and returns their results in order. Ctrl-C
/// stops it (episodes in flight end first) and raises `KeyboardInterrupt`.
#[pyfunction]
#[pyo3(signature = (genomes, settings = None, threads = 1))]
pub fn evaluate(
    py: Python<'_>,
    genomes: &Bound<'_, PyAny>,
    settings: Option<&PySettings>,
    threads: usize,
) -> PyResult<Vec<PyEvaluation>> {
    if threads == 0 {
        return Err(value("threads must be at least 1"));
    }
    let genomes = genomes_of(genomes)?;
    let settings = or_default(settings);
    let stop = Stop::new();
    let refs: Vec<&Genome> = genomes.iter().collect();
    let results = run_interruptible(
        py,
        |_: &Progress<_, ()>| Threads::new(threads).evaluate_genomes(&refs, &settings, &stop),
        || stop.request(),
        |_, ()| Ok(()),
    )?;
    Ok(results
        .map_err(runtime)?
        .into_iter()
        .map(PyEvaluation::from)
        .collect())
}

/// One episode of `genome` with its trace: the evaluation and the trace's columns (one row per
/// module per control step, the columns of `modbots-worker eval --trace`). `modbots.trace`
/// turns them into a DataFrame.
#[pyfunction]
#[pyo3(signature = (genome, settings = None))]
pub fn trace_columns<'py>(
    py: Python<'py>,
    genome: &PyGenome,
    settings: Option<&PySettings>,
) -> PyResult<(PyEvaluation, Bound<'py, PyDict>)> {
    let settings = or_default(settings);
    let genome = genome.genome.clone();
    let (evaluation, rows) = py.detach(move || {
        let mut rows = Vec::new();
        let probes = Probes {
            trace: Some(&mut rows),
            ..Probes::default()
        };
        let e = evaluate_with(&genome, &settings, probes);
        (e, rows)
    });
    Ok((evaluation.into(), columns(py, &rows)?))
}

/// Trace rows as named columns, in the CSV's column order.
fn columns<'py>(py: Python<'py>, rows: &[TraceRow]) -> PyResult<Bound<'py, PyDict>> {
    let n = rows.len();
    let mut step = Vec::with_capacity(n);
    let mut module = Vec::with_capacity(n);
    let mut floats: [Vec<f64>; 11] = std::array::from_fn(|_| Vec::with_capacity(n));
    for r in rows {
        let TraceRow {
            step: s,
            t,
            module: m,
            sensors,
            output,
            action,
            target_angle,
            joint_angle,
            root,
        } = *r;
        step.push(s);
        module.push(m);
        let values = [
            t,
            sensors[0],
            sensors[1],
            sensors[2],
            output,
            action,
            target_angle,
            joint_angle,
            root[0],
            root[1],
            root[2],
        ];
        for (column, v) in floats.iter_mut().zip(values) {
            column.push(v);
        }
    }
    let [t, s0, s1, s2, output, action, target, joint, rx, ry, rz] = floats;
    let d = PyDict::new(py);
    d.set_item("step", PyList::new(py, step)?)?;
    d.set_item("t", PyList::new(py, t)?)?;
    d.set_item("module", PyList::new(py, module)?)?;
    for (name, column) in [
        ("sensor_0", s0),
        ("sensor_1", s1),
        ("sensor_2", s2),
        ("output", output),
        ("action", action),
        ("target_angle", target),
        ("joint_angle", joint),
        ("root_x", rx),
        ("root_y", ry),
        ("root_z", rz),
    ] {
        d.set_item(name, PyList::new(py, column)?)?;
    }
    Ok(d)
}

/// Runs `genome`'s episode and writes its motion as an animated glTF 2.0 binary (`.glb`, as
/// `modbots replay --gltf` does); returns the evaluation.
#[pyfunction]
#[pyo3(signature = (genome, path, settings = None))]
pub fn write_gltf(
    py: Python<'_>,
    genome: &PyGenome,
    path: PathBuf,
    settings: Option<&PySettings>,
) -> PyResult<PyEvaluation> {
    let settings = or_default(settings);
    let genome = genome.genome.clone();
    let (evaluation, glb) = py.detach(move || {
        let mut motion = modbots_worker::motion::Motion::default();
        let probes = Probes {
            motion: Some(&mut motion),
            ..Probes::default()
        };
        let e = evaluate_with(&genome, &settings, probes);
        (e, modbots_master::viz::glb(&motion))
    });
    std::fs::write(&path, glb)?;
    Ok(evaluation.into())
}

/// The golden record's genomes of `controller` with their names (`worker/tests/golden/`), so
/// that the package's tests check the record in the wheel's own build. Not part of the API.
#[pyfunction]
pub fn _golden_genomes(controller: &str) -> PyResult<Vec<(String, PyGenome)>> {
    let kind = crate::genome::controller_kind(controller)?;
    Ok(modbots_worker::golden::genomes(kind)
        .into_iter()
        .map(|(name, genome)| (name, PyGenome { genome }))
        .collect())
}
