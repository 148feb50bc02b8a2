//! `modbots bench-scheduler`: how fast the scheduler dispatches jobs, against null workers over
//! loopback gRPC (they answer each job at once without simulating), so the figure is the
//! master's own cost per job plus the transport's. The store is not involved.

use crate::remote::RemotePool;
use modbots_common::body::InitialBody;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{ControllerKind, EvalSettings, Genome};
use modbots_proto::pb;
use modbots_proto::pb::evaluator_server::{Evaluator, EvaluatorServer};
use std::time::{Duration, Instant};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

/// A worker that answers every job at once with a valid result for a body whose modules are all
/// expressed, and fitness 0.
struct NullWorker {
    threads: u32,
}

#[tonic::async_trait]
impl Evaluator for NullWorker {
    type EvaluateStream = ReceiverStream<Result<pb::EvalResult, Status>>;

    async fn evaluate(
        &self,
        request: Request<pb::EvaluateRequest>,
    ) -> Result<Response<Self::EvaluateStream>, Status> {
        let jobs = request.into_inner().jobs;
        let (tx, rx) = tokio::sync::mpsc::channel(jobs.len().max(1));
        for job in jobs {
            let modules = job.genome.as_ref().map_or(1, |g| g.modules.len().max(1));
            let r = pb::EvalResult {
                job_id: job.job_id,
                status: pb::EvalStatus::Ok as i32,
                fitness: Some(0.0),
                expressed: (0..modules as u32).collect(),
                genome_modules: modules as u32,
                stop_time: 22.0,
                ..Default::default()
            };
            let _ = tx.send(Ok(r)).await;
        }
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn info(
        &self,
        _: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        Ok(Response::new(pb::InfoResponse {
            version: "null".into(),
            threads: self.threads,
            engine_fingerprint: modbots_worker::model::engine_fingerprint(),
        }))
    }
}

/// Serves `count` instances of an `Evaluator` (made by `make`) on loopback ports from a
/// background thread, and returns their addresses: the harness for null and deliberately faulty
/// workers (benchmarks here, fault tests in `tests/`).
pub fn serve_on_loopback<S: Evaluator>(
    count: usize,
    make: impl Fn() -> S + Send + 'static,
) -> Vec<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Runtime::new().expect("runtime");
        runtime.block_on(async move {
            let mut servers = Vec::new();
            for _ in 0..count {
                let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
                    .await
                    .expect("bind loopback");
                tx.send(listener.local_addr().expect("address").to_string())
                    .expect("send address");
                let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener);
                servers.push(tokio::spawn(
                    tonic::transport::Server::builder()
                        .add_service(EvaluatorServer::new(make()))
                        .serve_with_incoming(incoming),
                ));
            }
            for s in servers {
                let _ = s.await;
            }
        });
    });
    (0..count)
        .map(|_| rx.recv().expect("worker address"))
        .collect()
}

/// The benchmark's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SchedulerReport {
    /// Jobs dispatched and answered.
    pub jobs: usize,
    /// Null workers.
    pub workers: usize,
    /// In-flight jobs per worker.
    pub threads_per_worker: u32,
    /// Wall seconds for all jobs.
    pub seconds: f64,
    /// Jobs per second over loopback gRPC.
    pub dispatches_per_second: f64,
}

/// Dispatches `jobs` jobs (random sine genomes) to `workers` null workers.
pub fn run(jobs: usize, workers: usize, threads: u32) -> anyhow::Result<SchedulerReport> {
    let addresses = serve_on_loopback(workers, move || NullWorker { threads });
    let pool = RemotePool::connect(&addresses, Duration::from_secs(30))?;
    let genomes: Vec<Genome> = (0..jobs as u64)
        .map(|i| {
            Genome::random(
                ControllerKind::Sine,
                &InitialBody::default(),
                &mut Rng::new(1, Stream::Initial { individual: i }),
            )
        })
        .collect();
    let refs: Vec<&Genome> = genomes.iter().collect();
    let started = Instant::now();
    let results = pool.evaluate(&refs, &EvalSettings::default())?;
    let seconds = started.elapsed().as_secs_f64();
    anyhow::ensure!(results.len() == jobs, "lost results");
    Ok(SchedulerReport {
        jobs,
        workers,
        threads_per_worker: threads,
        seconds,
        dispatches_per_second: jobs as f64 / seconds,
    })
}
