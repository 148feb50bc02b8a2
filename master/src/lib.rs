//! The modbots master: the generational GA, the scheduler that evaluates its genomes, the store
//! that keeps every generation, the experiment service, the paper's reports, and the `modbots`
//! command line. Data flows one way: genome → scheduler (→ wire → worker) → result → store →
//! report.
//!
//! | module | layer |
//! |---|---|
//! | [`run`] | the GA loop over a run store: resume, fitness cache, refusals; [`run::ga`] the GA itself |
//! | [`scheduler`] | "evaluate these genomes": in-process threads, local worker processes, remote worker pools, one [`scheduler::Evaluate`] trait |
//! | [`store`] | the three SQLite files (run store, run index, experiment table) and their schema migrations |
//! | [`export`] | a run's tables as records, the columns of `modbots export` and of the Python package |
//! | [`service`] | `modbots serve`: the `Experiments` and `Workers` gRPC services over a shared worker pool |
//! | `report` | `modbots report`: reading runs, the statistics ([`report::stats`]), figures and HTML |
//! | [`viz`] | a body tree as SVG, an episode as animated glTF |
//! | [`bench`] | `bench-scheduler` and `bench-distribution` |
//! | [`stop`] | stopping work cleanly ([`stop::Stop`]) |
//! | [`cli`] | the command line: parse, then run with the binary's [`cli::Context`] |
//!
//! The simulator (the worker library, rapier) is linked only with the cargo feature `simulator`
//! (on by default): in-process evaluation, local worker processes, `replay` and the glTF
//! export. Without it the master evaluates on remote workers only.

pub mod bench;
pub mod cli;
pub mod export;
pub mod report;
pub mod run;
pub mod scheduler;
pub mod service;
pub mod stop;
pub mod store;
mod table;
pub mod viz;

pub use run::{RunSummary, run};
pub use scheduler::Evaluate;
pub use stop::{Stop, Stopped};
pub use store::{RunStore, STORE_FILE};
