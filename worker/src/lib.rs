//! The modbots worker: it builds a genome's robot in rapier3d, prunes colliding modules, runs the
//! episode and returns the fitness. It is stateless: an evaluation is a pure function of the
//! genome, the [`modbots_common::EvalSettings`] and the model version
//! ([`modbots_common::model`]), and it returns the [`modbots_common::Evaluation`] the master
//! expects.

pub mod bench;
pub mod cli;
pub mod episode;
pub mod export;
pub mod geometry;
pub mod golden;
pub use modbots_proto::join;
pub mod layout;
pub mod model;
pub mod motion;
pub mod prune;
pub mod sensors;
pub mod service;
pub mod trace;
