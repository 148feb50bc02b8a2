//! The package's exceptions, and the one place where Rust errors become Python ones:
//!
//! * `GenomeError` (a `ValueError`): a genome that does not decode or validate, with every
//!   problem as a `(path, reason)` pair in `errors`, as `modbots genome validate` reports them;
//! * `StoreInUseError`: a run store that a running master holds (read it when it has stopped);
//! * `StoreError`: a store that cannot be read (missing, damaged, of a newer schema).
//!
//! Bad arguments (an unknown controller, a settings field of the wrong type) are `ValueError`s
//! naming the argument; anything else is a `RuntimeError` with the whole chain of causes. The
//! one reader of a `config` argument (TOML text or a path) is here too.

use modbots_common::format::GenomeError as RustGenomeError;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use std::path::PathBuf;

pyo3::create_exception!(
    modbots,
    GenomeError,
    PyValueError,
    "A genome that does not decode or fails validation. `errors` lists every problem as a \
     (path, reason) pair, e.g. ('body.modules[7].angle', 'must be 0, 90, 180 or 270'); \
     `genome` is the genome's number in a file of several (from 1), else None."
);
pyo3::create_exception!(
    modbots,
    StoreInUseError,
    PyRuntimeError,
    "The run store is held by a running master; open it when the run has stopped."
);
pyo3::create_exception!(
    modbots,
    StoreError,
    PyRuntimeError,
    "A run store that cannot be read: missing, damaged, or of a newer schema than this package."
);

/// `GenomeError` for `error`; `genome` numbers it in a file of several (from 1).
pub(crate) fn genome_error(
    py: Python<'_>,
    error: &RustGenomeError,
    genome: Option<usize>,
) -> PyErr {
    let prefix = genome.map(|k| format!("genome {k}: ")).unwrap_or_default();
    let message = error
        .errors
        .iter()
        .map(|e| format!("{prefix}{e}"))
        .collect::<Vec<_>>()
        .join("\n");
    let err = GenomeError::new_err(message);
    let attach = || -> PyResult<()> {
        let pairs = error
            .errors
            .iter()
            .map(|e| PyTuple::new(py, [e.path.as_str(), e.reason.as_str()]))
            .collect::<PyResult<Vec<_>>>()?;
        let value = err.value(py);
        value.setattr("errors", pairs)?;
        value.setattr("genome", genome)?;
        Ok(())
    };
    match attach() {
        Ok(()) => err,
        Err(e) => e,
    }
}

/// The Python exception for an error of the master's store.
pub(crate) fn store_error(error: anyhow::Error) -> PyErr {
    if error
        .downcast_ref::<modbots_master::store::InUse>()
        .is_some()
    {
        StoreInUseError::new_err(format!("{error:#}"))
    } else {
        StoreError::new_err(format!("{error:#}"))
    }
}

/// A `RuntimeError` with the whole chain of causes.
pub(crate) fn runtime(error: anyhow::Error) -> PyErr {
    PyRuntimeError::new_err(format!("{error:#}"))
}

/// A `ValueError` with `message`.
pub(crate) fn value(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

/// The TOML text of a `config` argument: the text itself (a `str`), or the file it names (an
/// `os.PathLike`, returned too, so that errors can name it).
pub(crate) fn config_text(config: &Bound<'_, PyAny>) -> PyResult<(String, Option<PathBuf>)> {
    let pathlike = config.py().import("os")?.getattr("PathLike")?;
    if config.is_instance(&pathlike)? {
        let path: PathBuf = config.extract()?;
        return Ok((std::fs::read_to_string(&path)?, Some(path)));
    }
    let text = config.extract::<String>().map_err(|_| {
        PyTypeError::new_err("config must be TOML text (str) or a path (os.PathLike)")
    })?;
    Ok((text, None))
}
