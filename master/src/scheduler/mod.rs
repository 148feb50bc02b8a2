//! Where evaluations run. One trait, [`Evaluate`] ("evaluate these genomes"), implemented by
//! in-process threads ([`Threads`]), local worker processes ([`LocalProcesses`]) and pools of
//! remote workers ([`WorkerPool`]). Either way results come back by position, so a run's
//! results do not depend on the choice.
//!
//! The queue is of domain types ([`Job`]: a genome and its settings); protobuf exists only in
//! the gRPC link ([`GrpcLink`]), the scheduler's transport. A genome comes with the bytes it
//! travels as ([`Candidate`]), encoded once by the run loop, which stores the same bytes: the
//! scheduler neither copies a genome nor encodes it again. Jobs go to a worker several to a
//! message, sent by one dispatcher per worker that serves every batch in progress ([`Link`],
//! [`Session`]).

mod grpc;
mod link;
#[cfg(feature = "simulator")]
mod local_workers;
mod pool;
#[cfg(feature = "simulator")]
mod threads;

pub use grpc::{Dispatch, GrpcLink, GrpcSession, dial};
pub use link::{Job, Link, Lost, Session};
#[cfg(feature = "simulator")]
pub use local_workers::{LocalProcesses, LocalWorkers, serve_child};
pub use pool::{MAX_LOOKAHEAD, Member, Weighted, WorkerPool};
#[cfg(feature = "simulator")]
pub use threads::Threads;

use crate::stop::Stop;
use modbots_common::{EvalSettings, Evaluation, Genome};
use modbots_proto::WireGenome;

/// A genome to evaluate and its wire bytes: in-process threads simulate the one, workers get
/// the other.
#[derive(Debug, Clone, Copy)]
pub struct Candidate<'a> {
    /// The genome.
    pub genome: &'a Genome,
    /// Its bytes on the wire ([`WireGenome::of`] of `genome`).
    pub wire: &'a WireGenome,
}

impl<'a> Candidate<'a> {
    /// `genomes[i]` with `wires[i]`, for every `i`.
    pub fn pairs(genomes: &'a [Genome], wires: &'a [WireGenome]) -> Vec<Candidate<'a>> {
        assert_eq!(genomes.len(), wires.len(), "a wire genome for every genome");
        genomes
            .iter()
            .zip(wires)
            .map(|(genome, wire)| Candidate { genome, wire })
            .collect()
    }
}

/// Evaluates batches of genomes. Called by a run loop on its own thread (never from an async
/// task); implementations over the network schedule on the process's runtime.
pub trait Evaluate: Send + Sync {
    /// Evaluates every genome with `settings`; `results[i]` belongs to `genomes[i]`. Once `stop`
    /// is requested no new job starts, the episodes in flight end, and the batch fails with
    /// [`crate::stop::Stopped`].
    fn evaluate(
        &self,
        genomes: &[Candidate<'_>],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>>;

    /// What the evaluators are, for the run's first line ("2 local worker processes (2
    /// threads)").
    fn describe(&self) -> String;
}

impl<E: Evaluate + ?Sized> Evaluate for std::sync::Arc<E> {
    fn evaluate(
        &self,
        genomes: &[Candidate<'_>],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>> {
        (**self).evaluate(genomes, settings, stop)
    }

    fn describe(&self) -> String {
        (**self).describe()
    }
}
