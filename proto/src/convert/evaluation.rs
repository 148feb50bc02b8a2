//! Jobs and results on the wire: the master sends [`job_to_proto`] and reads
//! [`evaluation_from_proto`]; the worker reads [`job_from_proto`] and sends
//! [`evaluation_to_proto`].

use super::{WireError, err};
use crate::convert::{genome_from_proto, genome_to_proto, settings_from_proto, settings_to_proto};
use crate::pb;
use modbots_common::{EvalSettings, Evaluation, Genome, Status};

/// A decoded, validated job, as a worker receives it.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// The master's id for it, echoed in the result.
    pub id: String,
    /// The genome.
    pub genome: Genome,
    /// The settings.
    pub settings: EvalSettings,
}

/// A job message.
pub fn job_to_proto(id: String, genome: &Genome, settings: &EvalSettings) -> pb::EvalJob {
    pb::EvalJob {
        job_id: id,
        genome: Some(genome_to_proto(genome)),
        settings: Some(settings_to_proto(settings)),
    }
}

/// Decodes job `index` of a request, naming the offending field (prefixed with the job's
/// position, e.g. `jobs[3].genome.body.modules[7].angle`) on error.
pub fn job_from_proto(index: usize, j: &pb::EvalJob) -> Result<Job, WireError> {
    let pb::EvalJob {
        job_id,
        genome,
        settings,
    } = j;
    let at = |e: WireError, what: &str| WireError {
        field: [format!("jobs[{index}]"), what.to_string(), e.field]
            .into_iter()
            .filter(|p| !p.is_empty())
            .collect::<Vec<_>>()
            .join("."),
        reason: e.reason,
    };
    if job_id.is_empty() {
        return Err(err(format!("jobs[{index}].job_id"), "must not be empty"));
    }
    let genome = genome
        .as_ref()
        .ok_or_else(|| err(format!("jobs[{index}].genome"), "missing"))?;
    let settings = settings
        .as_ref()
        .ok_or_else(|| err(format!("jobs[{index}].settings"), "missing"))?;
    Ok(Job {
        id: job_id.clone(),
        genome: genome_from_proto(genome).map_err(|e| at(e, "genome"))?,
        settings: settings_from_proto(settings).map_err(|e| at(e, ""))?,
    })
}

/// A result as its wire message. `wall_ms` is the worker's wall time for the evaluation, which
/// is not part of the result proper.
pub fn evaluation_to_proto(id: &str, e: &Evaluation, wall_ms: f64) -> pb::EvalResult {
    let Evaluation {
        status,
        fitness,
        expressed,
        genome_modules,
        early_stopped,
        stop_time,
        sim_steps,
    } = e;
    let (status, error) = match status {
        Status::Ok => (pb::EvalStatus::Ok, String::new()),
        Status::Failed { reason } => (pb::EvalStatus::Failed, reason.clone()),
    };
    pb::EvalResult {
        job_id: id.to_string(),
        status: status as i32,
        fitness: *fitness,
        expressed: expressed.iter().map(|&i| i as u32).collect(),
        genome_modules: *genome_modules as u32,
        early_stopped: *early_stopped,
        stop_time: *stop_time,
        sim_steps: sim_steps.unwrap_or(0),
        error,
        wall_ms,
    }
}

/// A result message as an evaluation of a genome with `modules` modules, or why it is
/// malformed. A malformed result is not a result: the master re-dispatches the job and
/// quarantines the worker. The job id is the caller's to check.
pub fn evaluation_from_proto(r: &pb::EvalResult, modules: usize) -> Result<Evaluation, WireError> {
    let pb::EvalResult {
        job_id: _,
        status,
        fitness,
        expressed,
        genome_modules,
        early_stopped,
        stop_time,
        sim_steps,
        error,
        wall_ms: _,
    } = r;
    let status = match pb::EvalStatus::try_from(*status) {
        Ok(pb::EvalStatus::Ok) => Status::Ok,
        Ok(pb::EvalStatus::Failed) => Status::Failed {
            reason: error.clone(),
        },
        _ => return Err(err("status", format!("unknown status {status}"))),
    };
    let e = Evaluation {
        status,
        fitness: *fitness,
        expressed: expressed.iter().map(|&i| i as usize).collect(),
        genome_modules: *genome_modules as usize,
        early_stopped: *early_stopped,
        stop_time: *stop_time,
        sim_steps: Some(*sim_steps),
    };
    e.check(modules).map_err(|m| err("", m.to_string()))?;
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::ControllerKind;
    use modbots_common::body::InitialBody;
    use modbots_common::rng::{Rng, Stream};

    fn genome() -> Genome {
        Genome::random(
            ControllerKind::Sine,
            &InitialBody::default(),
            &mut Rng::new(2, Stream::Initial { individual: 0 }),
        )
    }

    #[test]
    fn jobs_and_results_round_trip() {
        let g = genome();
        let settings = EvalSettings::default();
        let job = job_from_proto(0, &job_to_proto("7".into(), &g, &settings)).unwrap();
        assert_eq!(
            job,
            Job {
                id: "7".into(),
                genome: g.clone(),
                settings
            }
        );
        let n = g.module_count();
        for status in [
            Status::Ok,
            Status::Failed {
                reason: "non-finite body state".into(),
            },
        ] {
            let e = Evaluation {
                fitness: (status == Status::Ok).then_some(3.25),
                status,
                expressed: (0..n).collect(),
                genome_modules: n,
                early_stopped: true,
                stop_time: 8.0,
                sim_steps: Some(400),
            };
            let wire = evaluation_to_proto("7", &e, 12.5);
            assert_eq!((wire.job_id.as_str(), wire.wall_ms), ("7", 12.5));
            assert_eq!(evaluation_from_proto(&wire, n).unwrap(), e);
        }
    }

    #[test]
    fn bad_jobs_and_results_name_what_is_wrong() {
        let g = genome();
        let mut j = job_to_proto("1".into(), &g, &EvalSettings::default());
        j.genome.as_mut().unwrap().modules[0].angle = 45;
        assert_eq!(
            job_from_proto(3, &j).unwrap_err().field,
            "jobs[3].genome.body.modules[0].angle"
        );
        let mut j = job_to_proto("1".into(), &g, &EvalSettings::default());
        j.settings.as_mut().unwrap().physics_step = -1.0;
        assert_eq!(job_from_proto(2, &j).unwrap_err().field, "jobs[2].settings");
        j.job_id.clear();
        assert_eq!(job_from_proto(2, &j).unwrap_err().field, "jobs[2].job_id");

        let n = g.module_count();
        let ok = pb::EvalResult {
            job_id: "1".into(),
            status: pb::EvalStatus::Ok as i32,
            fitness: Some(1.0),
            expressed: (0..n as u32).collect(),
            genome_modules: n as u32,
            stop_time: 22.0,
            ..Default::default()
        };
        assert!(evaluation_from_proto(&ok, n).is_ok());
        let unknown = pb::EvalResult {
            status: 9,
            ..ok.clone()
        };
        assert!(
            evaluation_from_proto(&unknown, n)
                .unwrap_err()
                .to_string()
                .contains("unknown status 9")
        );
        let no_fitness = pb::EvalResult {
            fitness: None,
            ..ok.clone()
        };
        assert!(
            evaluation_from_proto(&no_fitness, n)
                .unwrap_err()
                .to_string()
                .contains("fitness")
        );
        let other_genome = pb::EvalResult {
            genome_modules: n as u32 + 1,
            ..ok
        };
        assert!(evaluation_from_proto(&other_genome, n).is_err());
    }
}
