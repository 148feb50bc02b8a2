//! modbots' domain model: genomes of tree-shaped modular robots, their mutation, their four
//! controllers, the paper's presets, the evaluation settings and the seeded RNG streams.
//!
//! This crate is pure computation. It knows nothing of gRPC, the physics engine or storage, so
//! the master (which creates and mutates genomes) and the worker (which simulates them) share
//! exactly one definition of every rule. It also holds the evaluation contract ([`Evaluation`],
//! [`Status`]) and the model version ([`model`]) that master and worker agree on. See
//! `docs/genome.md` for the JSON format and `docs/reference.md` (`docs/reference.md` §1–§5) for the rules
//! implemented here.

pub mod body;
pub mod controller;
pub mod evaluation;
pub mod experiment;
pub mod float_text;
pub mod format;
pub mod genome;
#[cfg(feature = "cli")]
pub mod logging;
pub mod model;
pub mod mutation;
pub mod presets;
pub mod rng;
pub mod sensor_csv;
pub mod settings;
pub mod validate;

pub use evaluation::{Evaluation, Status};
pub use genome::Genome;
pub use model::{MODEL_VERSION, ModelVersion};
pub use presets::{ControllerKind, MutationRates};
pub use settings::EvalSettings;
