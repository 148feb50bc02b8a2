//! `Settings`: the evaluation settings (`[eval]`, `docs/simulation.md`), built from a preset and
//! keyword overrides with the command line's names and checks.

use crate::errors::value;
use modbots_common::EvalSettings;
use modbots_common::settings::EvalPreset;
use pyo3::exceptions::{PyAttributeError, PyTypeError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyString};
use serde_json::Value;

/// Evaluation settings: everything that changes an evaluation besides the genome.
#[pyclass(module = "modbots", name = "Settings", frozen, eq)]
#[derive(Clone, PartialEq)]
pub struct PySettings {
    pub(crate) settings: EvalSettings,
}

/// `settings`, or the paper's when none is given.
pub(crate) fn or_default(settings: Option<&PySettings>) -> EvalSettings {
    settings.map_or_else(EvalSettings::default, |s| s.settings.clone())
}

/// `value` as JSON, for the settings' serde (bool before int: Python's bool is an int).
fn json_value(key: &str, v: &Bound<'_, PyAny>) -> PyResult<Value> {
    if v.is_instance_of::<PyBool>() {
        Ok(Value::Bool(v.extract()?))
    } else if v.is_instance_of::<PyInt>() {
        match v.extract::<i64>() {
            Ok(i) => Ok(Value::from(i)),
            Err(_) => Ok(Value::from(v.extract::<u64>().map_err(|_| {
                value(format!("settings: {key} = {v} is out of range"))
            })?)),
        }
    } else if v.is_instance_of::<PyFloat>() {
        Ok(Value::from(v.extract::<f64>()?))
    } else if v.is_instance_of::<PyString>() {
        Ok(Value::String(v.extract()?))
    } else {
        Err(PyTypeError::new_err(format!(
            "settings: {key} must be a bool, an int, a float or a str, not {}",
            v.get_type().name()?
        )))
    }
}

/// `base` with `overrides` applied through serde (unknown names and wrong types named), checked.
fn with_overrides(
    base: &EvalSettings,
    overrides: Option<&Bound<'_, PyDict>>,
) -> PyResult<EvalSettings> {
    let Some(overrides) = overrides else {
        return Ok(base.clone());
    };
    let mut map = match serde_json::to_value(base).expect("settings serialize") {
        Value::Object(map) => map,
        _ => unreachable!("settings serialize to an object"),
    };
    for (k, v) in overrides.iter() {
        let key: String = k.extract()?;
        let v = json_value(&key, &v)?;
        map.insert(key, v);
    }
    let settings: EvalSettings =
        serde_path_to_error::deserialize(Value::Object(map)).map_err(|e| {
            let path = e.path().to_string();
            if path == "." {
                value(format!("settings: {}", e.into_inner()))
            } else {
                value(format!("settings: {path}: {}", e.into_inner()))
            }
        })?;
    settings.check().map_err(value)?;
    Ok(settings)
}

#[pymethods]
impl PySettings {
    /// The settings of `preset` ("paper", the default: a 2 s settle and a 20 s episode; or
    /// "original-timing") with any field overridden by keyword, by its `[eval]` name, e.g.
    /// `Settings(early_stop=False, controller_steps=50)`. Unknown names, wrong types and values
    /// no episode can run with raise `ValueError` naming the field.
    #[new]
    #[pyo3(signature = (preset = "paper", **overrides))]
    fn new(preset: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<PySettings> {
        let preset: EvalPreset = preset.parse().map_err(value)?;
        Ok(PySettings {
            settings: with_overrides(&EvalSettings::preset(preset), overrides)?,
        })
    }

    /// A copy with the given fields changed.
    #[pyo3(signature = (**overrides))]
    fn replace(&self, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<PySettings> {
        Ok(PySettings {
            settings: with_overrides(&self.settings, overrides)?,
        })
    }

    /// Reads the `[eval]` table of a TOML document (a settings file or an experiment config).
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<PySettings> {
        EvalSettings::from_toml_document(text)
            .map(|settings| PySettings { settings })
            .map_err(value)
    }

    /// The settings as a TOML document with an `[eval]` table (`modbots-worker settings`).
    fn to_toml(&self) -> String {
        self.settings.to_toml_document()
    }

    /// Every field by name.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let json = serde_json::to_string(&self.settings).expect("settings serialize");
        py.import("json")?.call_method1("loads", (json,))
    }

    fn __getattr__<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        self.to_dict(py)?
            .get_item(name)
            .map_err(|_| PyAttributeError::new_err(format!("Settings has no field {name:?}")))
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let fields = self.to_dict(py)?;
        let d = fields.cast::<PyDict>()?;
        let parts: Vec<String> = d
            .iter()
            .map(|(k, v)| Ok(format!("{}={}", k.extract::<String>()?, v.repr()?)))
            .collect::<PyResult<_>>()?;
        Ok(format!("modbots.Settings({})", parts.join(", ")))
    }
}
