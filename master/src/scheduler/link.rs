//! How the pool reaches one worker: one job out, one result back, in domain types. The gRPC
//! client ([`super::GrpcLink`]) is the real link; benchmarks plug in an in-process one to time
//! the scheduler alone.

use modbots_common::{EvalSettings, Evaluation, Genome};
use std::future::Future;

/// One job of a batch: its position (the job id on the wire), the genome and the settings.
#[derive(Debug, Clone, Copy)]
pub struct Job<'a> {
    /// Position in the batch; results come back by it.
    pub index: usize,
    /// The genome to evaluate.
    pub genome: &'a Genome,
    /// The settings to evaluate it with.
    pub settings: &'a EvalSettings,
}

/// Why a call produced no result. Either way the job goes back to the queue; a [`Lost::Malformed`]
/// answer also quarantines the worker, as it cannot be trusted with any job.
#[derive(Debug, Clone, PartialEq)]
pub enum Lost {
    /// The worker closed the call without a result.
    Closed,
    /// The call failed (connection refused or reset, an error status).
    Failed(String),
    /// The worker answered with something that is not this job's result.
    Malformed(String),
}

/// A connection to one worker.
pub trait Link: Clone + Send + Sync + 'static {
    /// Sends one job and waits for its result.
    fn call(&mut self, job: Job<'_>) -> impl Future<Output = Result<Evaluation, Lost>> + Send;
}
