//! The episode trace as CSV, shared by `modbots-worker eval --trace` and `modbots replay`: one
//! row per module per control step (the format `docs/simulation.md` and the README describe),
//! floats at full precision.

use crate::episode::TraceRow;
use modbots_common::float_text::full;
use serde::Serialize;
use std::path::Path;

/// One row as written.
#[derive(Serialize)]
struct TraceCsv {
    step: i64,
    #[serde(serialize_with = "full")]
    t: f64,
    module: usize,
    #[serde(serialize_with = "full")]
    sensor_0: f64,
    #[serde(serialize_with = "full")]
    sensor_1: f64,
    #[serde(serialize_with = "full")]
    sensor_2: f64,
    #[serde(serialize_with = "full")]
    output: f64,
    #[serde(serialize_with = "full")]
    action: f64,
    #[serde(serialize_with = "full")]
    target_angle: f64,
    #[serde(serialize_with = "full")]
    joint_angle: f64,
    #[serde(serialize_with = "full")]
    root_x: f64,
    #[serde(serialize_with = "full")]
    root_y: f64,
    #[serde(serialize_with = "full")]
    root_z: f64,
}

impl From<&TraceRow> for TraceCsv {
    fn from(r: &TraceRow) -> Self {
        let TraceRow {
            step,
            t,
            module,
            sensors,
            output,
            action,
            target_angle,
            joint_angle,
            root,
        } = *r;
        TraceCsv {
            step,
            t,
            module,
            sensor_0: sensors[0],
            sensor_1: sensors[1],
            sensor_2: sensors[2],
            output,
            action,
            target_angle,
            joint_angle,
            root_x: root[0],
            root_y: root[1],
            root_z: root[2],
        }
    }
}

/// Writes trace rows as CSV. An episode always has rows (the settle's first step at least).
pub fn write_csv(path: &Path, rows: &[TraceRow]) -> Result<(), String> {
    let fail = |e: csv::Error| format!("cannot write {}: {e}", path.display());
    let mut w = csv::Writer::from_path(path).map_err(fail)?;
    for r in rows {
        w.serialize(TraceCsv::from(r)).map_err(fail)?;
    }
    w.flush()
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}
