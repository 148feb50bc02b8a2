//! The modbots master: the GA, its evaluation (local threads today; gRPC workers next), the
//! SQLite run store with exact resume, and the `modbots` command line.

pub mod bench;
pub mod cli;
pub mod ga;
pub mod gltf;
pub mod local;
pub mod local_workers;
pub mod register;
pub mod remote;
mod report;
pub mod run;
pub mod service;
pub mod stats;
pub mod stop;
pub mod store;
pub mod svg;
pub mod wire;
