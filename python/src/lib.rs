//! `modbots._modbots`, the native half of the Python package `modbots`: the project's own
//! crates behind a small Python API, so that Python gets the same genomes, mutations,
//! evaluations and stores as the command line, bit for bit, and no second implementation.
//!
//! | module | what Python gets |
//! |---|---|
//! | [`client`] | `Client`, the `modbots serve` service: submit, list, watch (resumed), cancel, results |
//! | [`errors`] | the package's exceptions, and the one place Rust errors become them |
//! | [`genome`] | `Genome` (random, JSON, mutation, body tree, pictures and exports) and `Module` |
//! | [`settings`] | `Settings`, the evaluation settings (`[eval]`) |
//! | [`evaluate`] | `Evaluation`, `evaluate` on N threads without the GIL, `trace`, `write_gltf` |
//! | [`run`] | `run` and `resume`: the GA in this process, with progress and Ctrl-C |
//! | [`store`] | `RunStore`, a run directory opened read-only: config, generations, individuals |
//! | [`signals`] | waiting on Rust work while Python's signal handlers (Ctrl-C) still run |
//!
//! `python/modbots/__init__.py` adds what is better written in Python: DataFrames (or NumPy
//! arrays) from the columns this module returns.

mod client;
mod errors;
mod evaluate;
mod genome;
mod run;
mod settings;
mod signals;
mod store;

use pyo3::prelude::*;

/// The native module. Its contents are re-exported by the package `modbots`; import that.
#[pymodule]
fn _modbots(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("MODEL_VERSION", modbots_common::MODEL_VERSION)?;
    m.add("GenomeError", py.get_type::<errors::GenomeError>())?;
    m.add("StoreInUseError", py.get_type::<errors::StoreInUseError>())?;
    m.add("StoreError", py.get_type::<errors::StoreError>())?;
    m.add("ServiceError", py.get_type::<client::ServiceError>())?;
    m.add_class::<client::PyClient>()?;
    m.add_class::<client::PyWatch>()?;
    m.add_class::<genome::PyGenome>()?;
    m.add_class::<genome::PyBodyModule>()?;
    m.add_class::<settings::PySettings>()?;
    m.add_class::<evaluate::PyEvaluation>()?;
    m.add_class::<store::PyRunStore>()?;
    m.add_function(wrap_pyfunction!(genome::read_genomes, m)?)?;
    m.add_function(wrap_pyfunction!(genome::write_genomes, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::trace_columns, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::write_gltf, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::_golden_genomes, m)?)?;
    m.add_function(wrap_pyfunction!(run::run, m)?)?;
    m.add_function(wrap_pyfunction!(run::resume, m)?)?;
    Ok(())
}
