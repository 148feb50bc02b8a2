//! How the pool reaches one worker, in domain types: a [`Link`] opens a [`Session`], jobs (of
//! any batch) go out on it several at a time and results come back on it as they finish. The gRPC
//! client ([`super::GrpcLink`]) is the real link; benchmarks and tests plug in in-process ones
//! to time or probe the scheduler alone.

use modbots_common::{EvalSettings, Evaluation};
use modbots_proto::WireGenome;
use std::future::Future;

/// One job of a batch: its id on the session, its position in its batch, the genome and the
/// settings.
#[derive(Debug, Clone, Copy)]
pub struct Job<'a> {
    /// Unique on its session (one session carries the jobs of many batches); results come back
    /// by it.
    pub id: u64,
    /// Position in its batch (for links that treat jobs by it, such as tests').
    pub index: usize,
    /// The genome to evaluate, as it travels.
    pub genome: &'a WireGenome,
    /// The genome's module count, which a result is checked against.
    pub modules: usize,
    /// The settings to evaluate it with.
    pub settings: &'a EvalSettings,
}

/// Why a session produced no result for its jobs in flight. Either way they go back to the
/// queue; a [`Lost::Malformed`] answer also quarantines the worker, as it cannot be trusted with
/// any job.
#[derive(Debug, Clone, PartialEq)]
pub enum Lost {
    /// The worker closed the session with jobs unanswered.
    Closed,
    /// The session failed (connection refused or reset, an error status).
    Failed(String),
    /// The worker answered with something that is not a result of a job it holds.
    Malformed(String),
}

/// A connection to one worker.
pub trait Link: Clone + Send + Sync + 'static {
    /// A conversation with the worker: the pool keeps one open per worker while it has jobs there.
    type Session: Session;

    /// Opens a session. Dropping it abandons its jobs in flight (a worker skips those it has
    /// not started).
    fn open(&mut self) -> impl Future<Output = Result<Self::Session, Lost>> + Send;
}

/// Jobs out, results back, on one worker.
pub trait Session: Send + 'static {
    /// Gives up jobs sent on this session and not answered: the worker skips those it has not
    /// started, and a result of one that still comes is dropped, as is a second result of any
    /// job. (A result of a job never sent is malformed.)
    fn cancel(&mut self, ids: &[u64]);

    /// Sends jobs to the worker (as one message where the transport can), in order, without
    /// waiting for any result.
    fn send(&mut self, jobs: &[Job<'_>]) -> Result<(), Lost>;

    /// Whether jobs sent together share a message, so that sending them in groups pays. Links
    /// that make one call per job say no, and get each job as soon as there is room.
    fn packs_jobs(&self) -> bool {
        true
    }

    /// Waits for results: one or more, each of a job sent on this session and neither answered
    /// nor cancelled, with the job's id. Cancel-safe: a result is never lost by dropping the
    /// future.
    fn receive(&mut self) -> impl Future<Output = Result<Vec<(u64, Evaluation)>, Lost>> + Send;
}
