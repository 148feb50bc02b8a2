//! The `Experiments` and `Workers` services' messages: the service's views as protobuf, and, for
//! the command-line clients, protobuf as the JSON they print. Protobuf stops here (and in the
//! service's gRPC handlers, `api.rs` and `workers.rs`).

use super::experiment::StatusView;
use crate::store::{Best, ExperimentState, FitnessStats, GenerationRow, IndividualRow};
use modbots_proto::pb;
use serde::Serialize;

/// A state as its wire value.
pub(crate) fn state_to_proto(s: ExperimentState) -> pb::ExperimentState {
    match s {
        ExperimentState::Queued => pb::ExperimentState::Queued,
        ExperimentState::Running => pb::ExperimentState::Running,
        ExperimentState::Finished => pb::ExperimentState::Finished,
        ExperimentState::Cancelled => pb::ExperimentState::Cancelled,
        ExperimentState::Failed => pb::ExperimentState::Failed,
    }
}

/// A wire state as the service's (None for an unknown or unspecified value).
pub(crate) fn state_from_proto(v: i32) -> Option<ExperimentState> {
    match pb::ExperimentState::try_from(v).ok()? {
        pb::ExperimentState::Queued => Some(ExperimentState::Queued),
        pb::ExperimentState::Running => Some(ExperimentState::Running),
        pb::ExperimentState::Finished => Some(ExperimentState::Finished),
        pb::ExperimentState::Cancelled => Some(ExperimentState::Cancelled),
        pb::ExperimentState::Failed => Some(ExperimentState::Failed),
        pb::ExperimentState::Unspecified => None,
    }
}

/// The service's status of an experiment as a message.
pub(crate) fn status_to_proto(s: &StatusView) -> pb::ExperimentStatus {
    let StatusView {
        id,
        name,
        request_id,
        state,
        config,
        generation,
        best_fitness,
        evaluations,
        failures,
        error,
        submitted_unix,
        weight,
        // Not on the wire: clients compute it from the generations' wall times.
        rate: _,
    } = s;
    pb::ExperimentStatus {
        id: id.clone(),
        name: name.clone(),
        request_id: request_id.clone(),
        state: state_to_proto(*state) as i32,
        controller: config.controller.to_string(),
        seed: config.seed,
        population: config.population as u32,
        generations: config.generations,
        generation: *generation,
        best_fitness: *best_fitness,
        evaluations: *evaluations,
        failures: *failures,
        error: error.clone(),
        config_toml: config.to_toml(),
        submitted_unix: *submitted_unix,
        weight: *weight,
    }
}

/// A committed generation's statistics as a message.
pub(crate) fn generation_to_proto(g: &GenerationRow) -> pb::GenerationStats {
    let GenerationRow {
        generation,
        fitness,
        best_so_far,
        mean_genome_modules,
        mean_expressed_modules,
        evaluations,
        cache_hits,
        failures,
        wall_seconds,
    } = g;
    let [max, mean, median, min] = FitnessStats::columns(*fitness);
    pb::GenerationStats {
        generation: *generation,
        max,
        mean,
        median,
        min,
        best_so_far: best_so_far.map(|b: Best| b.fitness),
        mean_genome_modules: *mean_genome_modules,
        mean_expressed_modules: *mean_expressed_modules,
        evaluations: *evaluations as u32,
        cache_hits: *cache_hits as u32,
        failures: *failures as u32,
        wall_seconds: *wall_seconds,
    }
}

/// A stored individual as a message (the genome in its documented JSON form).
pub(crate) fn individual_to_proto(r: &IndividualRow) -> pb::StoredIndividual {
    pb::StoredIndividual {
        generation: r.generation,
        index: r.index as u32,
        genome_json: r.genome.clone(),
        fitness: r.fitness(),
        expressed_modules: r.evaluation.expressed.len() as u32,
        genome_modules: r.evaluation.genome_modules as u32,
        error: r.evaluation.status.reason().unwrap_or_default().to_string(),
    }
}

/// An experiment's status as a client sees it: `modbots list` prints it as a table or, like
/// `watch` and `cancel`, as JSON. Fields are in alphabetical order, the order this JSON has always
/// had.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentView {
    pub best_fitness: Option<f64>,
    pub controller: String,
    pub error: String,
    pub evaluations: u64,
    pub failures: u64,
    pub generation: Option<u64>,
    pub generations: u64,
    pub id: String,
    pub name: String,
    pub population: u32,
    pub request_id: String,
    pub seed: u64,
    /// The state (`None` for a value this build does not know), printed by its name
    /// (`unknown` for such a value).
    #[serde(serialize_with = "state_by_name")]
    pub state: Option<ExperimentState>,
    pub submitted_unix: i64,
    pub weight: u32,
}

impl From<pb::ExperimentStatus> for ExperimentView {
    fn from(s: pb::ExperimentStatus) -> Self {
        let pb::ExperimentStatus {
            id,
            name,
            request_id,
            state,
            controller,
            seed,
            population,
            generations,
            generation,
            best_fitness,
            evaluations,
            failures,
            error,
            config_toml: _,
            submitted_unix,
            weight,
        } = s;
        ExperimentView {
            best_fitness,
            controller,
            error,
            evaluations,
            failures,
            generation,
            generations,
            id,
            name,
            population,
            request_id,
            seed,
            state: state_from_proto(state),
            submitted_unix,
            weight,
        }
    }
}

impl ExperimentView {
    /// The state's name (`unknown` for a value this build does not know).
    pub fn state_name(&self) -> &'static str {
        self.state.map_or("unknown", ExperimentState::name)
    }
}

fn state_by_name<S: serde::Serializer>(
    state: &Option<ExperimentState>,
    s: S,
) -> Result<S::Ok, S::Error> {
    s.serialize_str(state.map_or("unknown", ExperimentState::name))
}

/// A generation's statistics as `modbots watch` and `results` print them (alphabetical order).
#[derive(Debug, Clone, Serialize)]
pub struct GenerationView {
    pub best_so_far: Option<f64>,
    pub cache_hits: u32,
    pub evaluations: u32,
    pub failures: u32,
    pub generation: u64,
    pub max: Option<f64>,
    pub mean: Option<f64>,
    pub mean_expressed_modules: f64,
    pub mean_genome_modules: f64,
    pub median: Option<f64>,
    pub min: Option<f64>,
    pub wall_seconds: f64,
}

impl From<pb::GenerationStats> for GenerationView {
    fn from(g: pb::GenerationStats) -> Self {
        let pb::GenerationStats {
            generation,
            max,
            mean,
            median,
            min,
            best_so_far,
            mean_genome_modules,
            mean_expressed_modules,
            evaluations,
            cache_hits,
            failures,
            wall_seconds,
        } = g;
        GenerationView {
            best_so_far,
            cache_hits,
            evaluations,
            failures,
            generation,
            max,
            mean,
            mean_expressed_modules,
            mean_genome_modules,
            median,
            min,
            wall_seconds,
        }
    }
}

/// A stored individual as `modbots results --individual` prints it, its genome as the genome
/// document itself (alphabetical order).
#[derive(Debug, Clone, Serialize)]
pub struct IndividualView {
    pub error: String,
    pub expressed_modules: u32,
    pub fitness: Option<f64>,
    pub generation: u64,
    pub genome: serde_json::Value,
    pub genome_modules: u32,
    pub index: u32,
    /// The genome's JSON text as stored (`--best-genome` prints it unchanged).
    #[serde(skip)]
    pub genome_json: String,
}

impl From<pb::StoredIndividual> for IndividualView {
    fn from(i: pb::StoredIndividual) -> Self {
        let pb::StoredIndividual {
            generation,
            index,
            genome_json,
            fitness,
            expressed_modules,
            genome_modules,
            error,
        } = i;
        IndividualView {
            error,
            expressed_modules,
            fitness,
            generation,
            genome: serde_json::from_str(&genome_json)
                .unwrap_or_else(|_| serde_json::Value::String(genome_json.clone())),
            genome_modules,
            index,
            genome_json,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_state_maps_to_the_wire_and_back() {
        for s in ExperimentState::ALL {
            assert_eq!(state_from_proto(state_to_proto(s) as i32), Some(s));
        }
        assert_eq!(state_from_proto(0), None);
        assert_eq!(state_from_proto(77), None);
    }
}
