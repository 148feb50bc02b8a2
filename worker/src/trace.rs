//! The episode trace as CSV, shared by `modbots-worker eval --trace` and `modbots replay`.

use crate::episode::TraceRow;
use std::path::Path;

/// The trace's CSV header.
pub const TRACE_HEADER: &str = "step,t,module,sensor_0,sensor_1,sensor_2,output,action,target_angle,joint_angle,root_x,root_y,root_z";

/// Writes trace rows as CSV (the format `docs/simulation.md` and the README describe): one row
/// per module per control step, floats at full precision.
pub fn write_csv(path: &Path, rows: &[TraceRow]) -> Result<(), String> {
    let mut text = String::with_capacity(rows.len() * 160);
    text.push_str(TRACE_HEADER);
    text.push('\n');
    use std::fmt::Write as _;
    for r in rows {
        let _ = writeln!(
            text,
            "{},{:?},{},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?}",
            r.step,
            r.t,
            r.module,
            r.sensors[0],
            r.sensors[1],
            r.sensors[2],
            r.output,
            r.action,
            r.target_angle,
            r.joint_angle,
            r.root[0],
            r.root[1],
            r.root[2]
        );
    }
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}
