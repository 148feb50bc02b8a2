//! The master's side of the wire: genomes out, results in. Protobuf types stop here.

use modbots_common::{EvalSettings, Genome};
use modbots_proto::pb;
use modbots_proto::{genome_to_proto, settings_to_proto};
use modbots_worker::episode::{Evaluation, Status};

/// A job message.
pub fn job_to_proto(id: String, genome: &Genome, settings: &EvalSettings) -> pb::EvalJob {
    pb::EvalJob {
        job_id: id,
        genome: Some(genome_to_proto(genome)),
        settings: Some(settings_to_proto(settings)),
    }
}

/// A result message as an evaluation of a genome with `modules` modules, or why it is
/// malformed (a malformed result is not a result: the job is re-dispatched and the worker
/// quarantined).
pub fn result_from_proto(r: &pb::EvalResult, modules: usize) -> Result<Evaluation, String> {
    let status = match pb::EvalStatus::try_from(r.status) {
        Ok(pb::EvalStatus::Ok) => Status::Ok,
        Ok(pb::EvalStatus::Failed) => Status::Failed {
            reason: r.error.clone(),
        },
        _ => return Err(format!("unknown status {}", r.status)),
    };
    match (&status, r.fitness) {
        (Status::Ok, Some(f)) if f.is_finite() && f >= 0.0 => {}
        (Status::Failed { .. }, None) => {}
        _ => {
            return Err(format!(
                "status {:?} with fitness {:?}",
                r.status, r.fitness
            ));
        }
    }
    let expressed: Vec<usize> = r.expressed.iter().map(|&i| i as usize).collect();
    let ascending = expressed.windows(2).all(|w| w[0] < w[1]);
    if r.genome_modules as usize != modules
        || expressed.first() != Some(&0)
        || !ascending
        || expressed.iter().any(|&i| i >= modules)
    {
        return Err(format!(
            "expressed modules {expressed:?} do not fit a genome of {modules} modules"
        ));
    }
    if !r.stop_time.is_finite() {
        return Err("non-finite stop time".into());
    }
    Ok(Evaluation {
        status,
        fitness: r.fitness,
        expressed,
        genome_modules: modules,
        early_stopped: r.early_stopped,
        stop_time: r.stop_time,
        sim_steps: r.sim_steps,
    })
}
