//! An experiment's configuration: everything a run is a pure function of, besides the code.
//!
//! As TOML:
//!
//! ```toml
//! controller = "copy"
//! seed = 7
//! population = 50        # defaults: the paper's
//! generations = 500
//! tournament = 4
//! reuse_fitness = true   # identical genomes reuse a stored fitness (same results either way)
//!
//! [rates]                # default: the paper's preset for the controller
//! body = 0.32
//! control = 0.08
//! sigma = 0.2
//!
//! [initial_body]         # default: depth 5, N(0.75, 0.35), at least 3 modules
//! [eval]                 # EvalSettings; default: the paper's episode
//! ```

use crate::body::InitialBody;
use crate::presets::{ControllerKind, MutationRates};
use crate::settings::EvalSettings;
use serde::{Deserialize, Serialize};

/// Largest population accepted (a guard against typos such as 10⁹, not a physical limit).
pub const MAX_POPULATION: usize = 100_000;
/// Largest number of generations accepted.
pub const MAX_GENERATIONS: u64 = 1_000_000;

/// A complete experiment configuration, resolved (no field left implicit).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Controller type of every individual.
    pub controller: ControllerKind,
    /// Experiment seed: every random draw derives from it.
    pub seed: u64,
    /// Individuals per generation (the paper: 50).
    pub population: usize,
    /// Offspring generations after the initial one (the paper: 500), so a run evaluates
    /// `population × (generations + 1)` individuals.
    pub generations: u64,
    /// Tournament size, aspirants drawn with replacement (the paper: 4).
    pub tournament: usize,
    /// Mutation rates and σ.
    pub rates: MutationRates,
    /// Random initial bodies.
    pub initial_body: InitialBody,
    /// Evaluation settings.
    pub eval: EvalSettings,
    /// Reuse the stored fitness of a genome identical to one already evaluated.
    pub reuse_fitness: bool,
}

/// What `modbots run --seed --generations --population` (and Python's `modbots.run`) lay over
/// a resolved configuration. The controller is not here: it replaces a file's before defaults
/// are resolved ([`ExperimentConfig::from_toml_with_controller`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Overrides {
    /// The seed.
    pub seed: Option<u64>,
    /// Offspring generations.
    pub generations: Option<u64>,
    /// Individuals per generation.
    pub population: Option<usize>,
}

/// The TOML form, where everything but the controller may be left out.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExperimentToml {
    controller: ControllerKind,
    #[serde(default = "default_seed")]
    seed: u64,
    #[serde(default = "default_population")]
    population: usize,
    #[serde(default = "default_generations")]
    generations: u64,
    #[serde(default = "default_tournament")]
    tournament: usize,
    rates: Option<MutationRates>,
    #[serde(default)]
    initial_body: InitialBody,
    #[serde(default)]
    eval: EvalSettings,
    #[serde(default = "default_true")]
    reuse_fitness: bool,
}

fn default_seed() -> u64 {
    1
}
fn default_population() -> usize {
    50
}
fn default_generations() -> u64 {
    500
}
fn default_tournament() -> usize {
    4
}
fn default_true() -> bool {
    true
}

impl ExperimentConfig {
    /// The paper's experiment for one controller and seed.
    pub fn paper(controller: ControllerKind, seed: u64) -> Self {
        ExperimentConfig {
            controller,
            seed,
            population: default_population(),
            generations: default_generations(),
            tournament: default_tournament(),
            rates: MutationRates::paper(controller),
            initial_body: InitialBody::default(),
            eval: EvalSettings::default(),
            reuse_fitness: true,
        }
    }

    /// Reads a TOML experiment file; omitted fields take the paper's values.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let t: ExperimentToml =
            toml::from_str(text).map_err(|e| format!("invalid experiment: {e}"))?;
        let config = ExperimentConfig {
            controller: t.controller,
            seed: t.seed,
            population: t.population,
            generations: t.generations,
            tournament: t.tournament,
            rates: t
                .rates
                .unwrap_or_else(|| MutationRates::paper(t.controller)),
            initial_body: t.initial_body,
            eval: t.eval,
            reuse_fitness: t.reuse_fitness,
        };
        config.check()?;
        Ok(config)
    }

    /// Reads a TOML experiment file as [`ExperimentConfig::from_toml`] does, with `controller`
    /// (if given) replacing the file's before defaults are resolved, so that the rates the file
    /// leaves out take the new controller's presets (`modbots run --config F --controller C`).
    pub fn from_toml_with_controller(
        text: &str,
        controller: Option<ControllerKind>,
    ) -> Result<Self, String> {
        match (controller, text.parse::<toml::Table>()) {
            (Some(c), Ok(mut table)) => {
                table.insert("controller".into(), toml::Value::String(c.name().into()));
                ExperimentConfig::from_toml(&table.to_string())
            }
            _ => ExperimentConfig::from_toml(text),
        }
    }

    /// `self` with `overrides` laid over it, checked.
    pub fn with_overrides(mut self, overrides: Overrides) -> Result<Self, String> {
        let Overrides {
            seed,
            generations,
            population,
        } = overrides;
        if let Some(s) = seed {
            self.seed = s;
        }
        if let Some(g) = generations {
            self.generations = g;
        }
        if let Some(p) = population {
            self.population = p;
        }
        self.check()?;
        Ok(self)
    }

    /// The resolved configuration as TOML (every field written out).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("configs serialize")
    }

    /// Rejects configurations no run can use, naming the field.
    pub fn check(&self) -> Result<(), String> {
        if !(1..=MAX_POPULATION).contains(&self.population) {
            return Err(format!(
                "population must be 1..={MAX_POPULATION}, got {}",
                self.population
            ));
        }
        if self.generations > MAX_GENERATIONS {
            return Err(format!(
                "generations must be at most {MAX_GENERATIONS}, got {}",
                self.generations
            ));
        }
        if !(1..=1000).contains(&self.tournament) {
            return Err(format!(
                "tournament must be 1..=1000, got {}",
                self.tournament
            ));
        }
        if self.population < self.tournament {
            return Err(format!(
                "population {} is smaller than the tournament size {}",
                self.population, self.tournament
            ));
        }
        self.rates.check().map_err(|e| format!("rates: {e}"))?;
        self.initial_body.check()?;
        self.eval.check()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_toml_is_the_paper_experiment() {
        let c = ExperimentConfig::from_toml("controller = \"copy\"\nseed = 3\n").unwrap();
        assert_eq!(c, ExperimentConfig::paper(ControllerKind::Copy, 3));
        assert_eq!(ExperimentConfig::from_toml(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn bad_experiments_name_the_field() {
        for (text, needle) in [
            (
                "controller = \"copy\"\npopulation = 1000000000\n",
                "population",
            ),
            ("controller = \"copy\"\ntournament = 0\n", "tournament"),
            (
                "controller = \"copy\"\npopulation = 3\n",
                "smaller than the tournament",
            ),
            ("controller = \"copy\"\npopulaton = 5\n", "populaton"),
            ("controller = \"hybrid\"\n", "hybrid"),
            (
                "controller = \"sine\"\n[rates]\nbody = -1\ncontrol = 0.1\nsigma = 0.5\n",
                "body",
            ),
            (
                "controller = \"sine\"\n[eval]\nphysics_step = 0\n",
                "physics_step",
            ),
            (
                "controller = \"sine\"\n[initial_body]\ndepth = 1\nmu = 0.75\nsd = 0.35\nmin_modules = 3\n",
                "depth",
            ),
        ] {
            let err = ExperimentConfig::from_toml(text).unwrap_err();
            assert!(err.contains(needle), "{text}: {err}");
        }
    }
}
