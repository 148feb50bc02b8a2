//! Controllers without physics: sensor readings from CSV in, outputs and actions out.
//!
//! The input has the header `step,module,sensor_0,sensor_1,sensor_2` and one row per module per
//! controller call. `step` counts controller calls from 1 (the worker's trace uses the same
//! numbering, its settle steps being ≤ 0); `module` is the DFS index. A missing row reads 0, as
//! an absent or unexpressed module does. The output is `step,module,output,action` for every
//! module of the genome at every step, numbers in shortest round-trip form.

use crate::controller::robot::{ModuleAction, RobotController, Sensors};
use crate::genome::Genome;
use crate::settings::EvalSettings;
use std::collections::BTreeMap;
use std::fmt::Write;

/// The expected input header.
pub const INPUT_HEADER: &str = "step,module,sensor_0,sensor_1,sensor_2";
/// The output header.
pub const OUTPUT_HEADER: &str = "step,module,output,action";

/// Sensor readings by (step, module).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SensorTable {
    rows: BTreeMap<(u32, usize), Sensors>,
}

impl SensorTable {
    /// Parses the CSV text, rejecting bad rows with their line number. Rows with `step ≤ 0`
    /// (settle steps of a worker trace) are skipped: controllers are not called then. Extra
    /// columns after the sensors (the rest of a trace row) are allowed only if the header names
    /// them, so a trace file can be fed in as it is.
    pub fn parse(text: &str) -> Result<SensorTable, String> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let (_, header) = lines.next().ok_or("empty input: expected a CSV header")?;
        let columns: Vec<&str> = header.split(',').map(str::trim).collect();
        let find = |name: &str| {
            columns.iter().position(|c| *c == name).ok_or_else(|| {
                format!("line 1: the header lacks column {name:?} (expected {INPUT_HEADER})")
            })
        };
        let idx = [
            find("step")?,
            find("module")?,
            find("sensor_0")?,
            find("sensor_1")?,
            find("sensor_2")?,
        ];
        let mut rows = BTreeMap::new();
        for (n, line) in lines {
            let line_no = n + 1;
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != columns.len() {
                return Err(format!(
                    "line {line_no}: {} fields, the header has {}",
                    fields.len(),
                    columns.len()
                ));
            }
            let step: i64 = fields[idx[0]].parse().map_err(|_| {
                format!(
                    "line {line_no}: step {:?} is not an integer",
                    fields[idx[0]]
                )
            })?;
            let module: usize = fields[idx[1]].parse().map_err(|_| {
                format!(
                    "line {line_no}: module {:?} is not a DFS index",
                    fields[idx[1]]
                )
            })?;
            let mut s = [0.0; 3];
            for (k, v) in s.iter_mut().enumerate() {
                let text = fields[idx[2 + k]];
                *v = text
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        format!("line {line_no}: sensor_{k} {text:?} is not a finite number")
                    })?;
            }
            if step <= 0 {
                continue;
            }
            let step = u32::try_from(step)
                .map_err(|_| format!("line {line_no}: step {step} is too large"))?;
            if rows.insert((step, module), s).is_some() {
                return Err(format!(
                    "line {line_no}: a second row for step {step}, module {module}"
                ));
            }
        }
        Ok(SensorTable { rows })
    }

    /// The last step with a row (0 for an empty table).
    pub fn last_step(&self) -> u32 {
        self.rows.keys().map(|k| k.0).max().unwrap_or(0)
    }

    /// The largest module index with a row.
    pub fn max_module(&self) -> Option<usize> {
        self.rows.keys().map(|k| k.1).max()
    }

    /// Readings of `module` at `step`, 0 when there is no row.
    pub fn get(&self, step: u32, module: usize) -> Sensors {
        self.rows.get(&(step, module)).copied().unwrap_or([0.0; 3])
    }
}

/// Runs the genome's controller for `steps` calls on the table's readings and writes the output
/// CSV, header included.
pub fn activate(
    genome: &Genome,
    settings: &EvalSettings,
    table: &SensorTable,
    steps: u32,
) -> Result<String, String> {
    let n = genome.module_count();
    if let Some(m) = table.max_module()
        && m >= n
    {
        return Err(format!(
            "the input has rows for module {m}, but the genome has only {n} modules"
        ));
    }
    let mut controller = RobotController::new(genome, settings);
    let mut sensors = vec![[0.0; 3]; n];
    let mut out = vec![
        ModuleAction {
            output: 0.0,
            action: 0.0
        };
        n
    ];
    let mut csv = String::from(OUTPUT_HEADER);
    csv.push('\n');
    for step in 1..=steps {
        for (i, s) in sensors.iter_mut().enumerate() {
            *s = table.get(step, i);
        }
        controller.step(&sensors, &mut out);
        for (i, a) in out.iter().enumerate() {
            writeln!(csv, "{step},{i},{:?},{:?}", a.output, a.action).expect("write to String");
        }
    }
    Ok(csv)
}
