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

/// The service's status of an experiment as a message.
pub(crate) fn status_to_proto(s: &crate::service::StatusView) -> pb::ExperimentStatus {
    use crate::service::StateView as St;
    let state = match s.state {
        St::Queued => pb::ExperimentState::Queued,
        St::Running => pb::ExperimentState::Running,
        St::Finished => pb::ExperimentState::Finished,
        St::Cancelled => pb::ExperimentState::Cancelled,
        St::Failed => pb::ExperimentState::Failed,
    };
    pb::ExperimentStatus {
        id: s.id.clone(),
        name: s.name.clone(),
        request_id: s.request_id.clone(),
        state: state as i32,
        controller: s.config.controller.to_string(),
        seed: s.config.seed,
        population: s.config.population as u32,
        generations: s.config.generations,
        generation: s.generation,
        best_fitness: s.best_fitness,
        evaluations: s.evaluations,
        failures: s.failures,
        error: s.error.clone(),
        config_toml: s.config.to_toml(),
        submitted_unix: s.submitted_unix,
    }
}

/// A committed generation's statistics as a message.
pub(crate) fn generation_to_proto(g: &crate::store::GenerationRow) -> pb::GenerationStats {
    pb::GenerationStats {
        generation: g.generation,
        max: g.max,
        mean: g.mean,
        median: g.median,
        min: g.min,
        best_so_far: g.best_so_far,
        mean_genome_modules: g.mean_genome_modules,
        mean_expressed_modules: g.mean_expressed_modules,
        evaluations: g.evaluations as u32,
        cache_hits: g.cache_hits as u32,
        failures: g.failures as u32,
        wall_seconds: g.wall_seconds,
    }
}

/// A stored individual as a message (the genome in its documented JSON form).
pub(crate) fn individual_to_proto(r: &crate::store::IndividualRow) -> pb::StoredIndividual {
    pb::StoredIndividual {
        generation: r.generation,
        index: r.index as u32,
        genome_json: r.genome.clone(),
        fitness: r.fitness,
        expressed_modules: r.expressed_count as u32,
        genome_modules: r.genome_modules as u32,
        error: r.error.clone().unwrap_or_default(),
    }
}

/// The name of a state as the CLI prints it.
pub(crate) fn state_name(state: i32) -> &'static str {
    match pb::ExperimentState::try_from(state) {
        Ok(pb::ExperimentState::Queued) => "queued",
        Ok(pb::ExperimentState::Running) => "running",
        Ok(pb::ExperimentState::Finished) => "finished",
        Ok(pb::ExperimentState::Cancelled) => "cancelled",
        Ok(pb::ExperimentState::Failed) => "failed",
        _ => "unknown",
    }
}

/// An experiment's status as JSON, for `modbots list`, `watch` and `results`.
pub(crate) fn status_json(s: &pb::ExperimentStatus) -> serde_json::Value {
    serde_json::json!({
        "id": s.id,
        "name": s.name,
        "request_id": s.request_id,
        "state": state_name(s.state),
        "controller": s.controller,
        "seed": s.seed,
        "population": s.population,
        "generations": s.generations,
        "generation": s.generation,
        "best_fitness": s.best_fitness,
        "evaluations": s.evaluations,
        "failures": s.failures,
        "error": s.error,
        "submitted_unix": s.submitted_unix,
    })
}

/// A generation's statistics as JSON.
pub(crate) fn generation_json(g: &pb::GenerationStats) -> serde_json::Value {
    serde_json::json!({
        "generation": g.generation,
        "max": g.max,
        "mean": g.mean,
        "median": g.median,
        "min": g.min,
        "best_so_far": g.best_so_far,
        "mean_genome_modules": g.mean_genome_modules,
        "mean_expressed_modules": g.mean_expressed_modules,
        "evaluations": g.evaluations,
        "cache_hits": g.cache_hits,
        "failures": g.failures,
        "wall_seconds": g.wall_seconds,
    })
}

/// A stored individual as JSON, its genome as the genome document itself.
pub(crate) fn individual_json(i: &pb::StoredIndividual) -> serde_json::Value {
    let genome: serde_json::Value = serde_json::from_str(&i.genome_json)
        .unwrap_or(serde_json::Value::String(i.genome_json.clone()));
    serde_json::json!({
        "generation": i.generation,
        "index": i.index,
        "fitness": i.fitness,
        "expressed_modules": i.expressed_modules,
        "genome_modules": i.genome_modules,
        "error": i.error,
        "genome": genome,
    })
}
