//! The worker's side of the wire: jobs in, results out. Protobuf types stop here.

use crate::episode::{Evaluation, Status};
use modbots_common::{EvalSettings, Genome};
use modbots_proto::pb;
use modbots_proto::{WireError, genome_from_proto, settings_from_proto};

/// A decoded, validated job.
pub struct Job {
    /// The master's id for it.
    pub id: String,
    /// The genome.
    pub genome: Genome,
    /// The settings.
    pub settings: EvalSettings,
}

/// Decodes a job, naming the offending field (prefixed with the job's position) on error.
pub fn job_from_proto(index: usize, j: &pb::EvalJob) -> Result<Job, WireError> {
    let at = |e: WireError, what: &str| WireError {
        field: format!(
            "jobs[{index}].{what}{}{}",
            if e.field.is_empty() { "" } else { "." },
            e.field
        ),
        reason: e.reason,
    };
    if j.job_id.is_empty() {
        return Err(WireError {
            field: format!("jobs[{index}].job_id"),
            reason: "must not be empty".into(),
        });
    }
    let genome = j.genome.as_ref().ok_or_else(|| WireError {
        field: format!("jobs[{index}].genome"),
        reason: "missing".into(),
    })?;
    let settings = j.settings.as_ref().ok_or_else(|| WireError {
        field: format!("jobs[{index}].settings"),
        reason: "missing".into(),
    })?;
    Ok(Job {
        id: j.job_id.clone(),
        genome: genome_from_proto(genome).map_err(|e| at(e, "genome"))?,
        settings: settings_from_proto(settings).map_err(|e| WireError {
            field: format!("jobs[{index}].{}", e.field),
            reason: e.reason,
        })?,
    })
}

/// A result as its wire message.
pub fn result_to_proto(id: &str, e: &Evaluation, wall_ms: f64) -> pb::EvalResult {
    let (status, error) = match &e.status {
        Status::Ok => (pb::EvalStatus::Ok, String::new()),
        Status::Failed { reason } => (pb::EvalStatus::Failed, reason.clone()),
    };
    pb::EvalResult {
        job_id: id.to_string(),
        status: status as i32,
        fitness: e.fitness,
        expressed: e.expressed.iter().map(|&i| i as u32).collect(),
        genome_modules: e.genome_modules as u32,
        early_stopped: e.early_stopped,
        stop_time: e.stop_time,
        sim_steps: e.sim_steps,
        error,
        wall_ms,
    }
}
