//! modbots' domain model: genomes of tree-shaped modular robots, their mutation, their four
//! controllers, the paper's presets, the evaluation settings and the seeded RNG streams.
//!
//! This crate is pure computation. It knows nothing of gRPC, the physics engine or storage, so
//! the master (which creates and mutates genomes) and the worker (which simulates them) share
//! exactly one definition of every rule. See `docs/genome.md` for the JSON format and
//! `../shared/reference/original-system.md` (§1–§5) for the rules implemented here.

pub mod body;
pub mod controller;
pub mod experiment;
pub mod format;
pub mod genome;
pub mod mutation;
pub mod presets;
pub mod rng;
pub mod sensor_csv;
pub mod settings;
pub mod validate;

pub use genome::Genome;
pub use presets::{ControllerKind, MutationRates};
pub use settings::EvalSettings;
