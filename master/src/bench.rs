//! The master's benchmarks.
//!
//! * `modbots bench-scheduler`: how fast the scheduler dispatches jobs to null workers, which
//!   answer each job at once without simulating. In process (links that answer directly), the
//!   figure is the master's own cost per job; over loopback gRPC it adds the transport's. The
//!   store is not involved.
//! * `modbots bench-distribution`: the same short run on 2 local worker processes (1 thread
//!   each) and on 2 threads in one process, to show what distribution costs.

use crate::scheduler::{Job, Link, Lost, WorkerPool};
use crate::stop::Stop;
use modbots_common::body::InitialBody;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{ControllerKind, EvalSettings, Evaluation, Genome, ModelVersion, Status};
use modbots_proto::pb;
use modbots_proto::pb::evaluator_server::{Evaluator, EvaluatorServer};
use std::time::{Duration, Instant};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response};

/// A worker that answers every job at once with a valid result for a body whose modules are all
/// expressed, and fitness 0.
struct NullWorker {
    threads: u32,
}

/// The null answer for a genome of `modules` modules (also the scheduler's tests' answer).
pub(crate) fn null_evaluation(modules: usize) -> Evaluation {
    Evaluation {
        status: Status::Ok,
        fitness: Some(0.0),
        expressed: (0..modules).collect(),
        genome_modules: modules,
        early_stopped: false,
        stop_time: 22.0,
        sim_steps: Some(0),
    }
}

/// The null worker's answer to a job message.
fn null_result(job: &pb::EvalJob) -> pb::EvalResult {
    let modules = job.genome.as_ref().map_or(1, |g| g.modules.len().max(1));
    modbots_proto::evaluation_to_proto(&job.job_id, &null_evaluation(modules), 0.0)
}

/// An in-process link to a null worker: no transport at all, so only the scheduler is timed.
#[derive(Clone)]
struct NullLink;

impl Link for NullLink {
    async fn call(&mut self, job: Job<'_>) -> Result<Evaluation, Lost> {
        Ok(null_evaluation(job.genome.module_count()))
    }
}

#[tonic::async_trait]
impl Evaluator for NullWorker {
    type EvaluateStream = ReceiverStream<Result<pb::EvalResult, tonic::Status>>;

    async fn evaluate(
        &self,
        request: Request<pb::EvaluateRequest>,
    ) -> Result<Response<Self::EvaluateStream>, tonic::Status> {
        let jobs = request.into_inner().jobs;
        let (tx, rx) = tokio::sync::mpsc::channel(jobs.len().max(1));
        for job in jobs {
            let _ = tx.send(Ok(null_result(&job))).await;
        }
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn info(
        &self,
        _: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, tonic::Status> {
        Ok(Response::new(pb::InfoResponse {
            version: "null".into(),
            threads: self.threads,
            engine_fingerprint: ModelVersion::CURRENT.identity(),
        }))
    }
}

/// Serves `count` instances of an `Evaluator` (made by `make`) on loopback ports from a
/// background thread, and returns their addresses: the harness for null and deliberately faulty
/// workers (benchmarks here, fault tests in `tests/`). They stand in for worker processes, so
/// they get a runtime of their own on their own thread, as a worker process has, rather than
/// share the scheduler's.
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

/// One dispatch measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Dispatch {
    /// Jobs dispatched and answered.
    pub jobs: usize,
    /// Wall seconds for all jobs (converting the genomes to jobs included).
    pub seconds: f64,
    /// Jobs per second.
    pub dispatches_per_second: f64,
}

/// The scheduler benchmark's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SchedulerReport {
    /// Null workers.
    pub workers: usize,
    /// In-flight jobs per worker.
    pub threads_per_worker: u32,
    /// Against in-process null links: the master's own cost.
    pub in_process: Dispatch,
    /// Against null `Evaluator` services over loopback gRPC.
    pub loopback_grpc: Dispatch,
}

fn random_genomes(count: usize) -> Vec<Genome> {
    (0..count as u64)
        .map(|i| {
            Genome::random(
                ControllerKind::Sine,
                &InitialBody::default(),
                &mut Rng::new(1, Stream::Initial { individual: i }),
            )
        })
        .collect()
}

async fn dispatch<L: Link>(pool: &WorkerPool<L>, genomes: Vec<Genome>) -> anyhow::Result<Dispatch> {
    let n = genomes.len();
    let started = Instant::now();
    let results = pool
        .evaluate_batch(genomes, EvalSettings::default(), &Stop::new(), 1)
        .await?;
    let seconds = started.elapsed().as_secs_f64();
    anyhow::ensure!(results.len() == n, "lost results");
    Ok(Dispatch {
        jobs: n,
        seconds,
        dispatches_per_second: n as f64 / seconds,
    })
}

/// Dispatches `in_process_jobs` jobs (random sine genomes) to `workers` in-process null links,
/// then `grpc_jobs` to as many null workers over loopback gRPC.
pub async fn scheduler(
    in_process_jobs: usize,
    grpc_jobs: usize,
    workers: usize,
    threads: u32,
) -> anyhow::Result<SchedulerReport> {
    let links = (0..workers)
        .map(|w| (format!("null-{w}"), NullLink, threads as usize))
        .collect();
    let pool = WorkerPool::with_links(links, Duration::from_secs(30))?;
    let in_process = dispatch(&pool, random_genomes(in_process_jobs)).await?;

    let addresses = serve_on_loopback(workers, move || NullWorker { threads });
    let pool = WorkerPool::connect(&addresses, Duration::from_secs(30), None).await?;
    let loopback_grpc = dispatch(&pool, random_genomes(grpc_jobs)).await?;
    Ok(SchedulerReport {
        workers,
        threads_per_worker: threads,
        in_process,
        loopback_grpc,
    })
}

/// One timed run of the distribution benchmark.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Trial {
    /// `workers` (2 local worker processes, 1 thread each) or `threads` (2 in one process).
    pub evaluators: String,
    /// Wall seconds of the run (worker start-up excluded).
    pub seconds: f64,
    /// Simulated evaluations (cache hits excluded) per wall second.
    pub evaluations_per_second: f64,
}

/// The distribution benchmark's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DistributionReport {
    /// The experiment: controller, seed and generations (paper settings otherwise).
    pub controller: String,
    /// Seed.
    pub seed: u64,
    /// Offspring generations.
    pub generations: u64,
    /// Simulated evaluations per run (the same in every trial).
    pub evaluations: usize,
    /// Every trial, in the order run (alternating).
    pub trials: Vec<Trial>,
    /// Best evaluations per second on worker processes ÷ best on threads.
    pub efficiency: f64,
    /// Every trial produced the same generation statistics, bit for bit.
    pub identical: bool,
}

/// Runs the experiment `repeats` times on each kind of evaluator, alternating, in scratch
/// directories under the system's temporary directory (removed afterwards).
#[cfg(feature = "simulator")]
pub fn distribution(
    config: modbots_common::experiment::ExperimentConfig,
    repeats: usize,
    runtime: &tokio::runtime::Handle,
) -> anyhow::Result<DistributionReport> {
    use crate::run::RunSummary;
    use crate::scheduler::{Evaluate, LocalProcesses, Threads};
    use crate::store::GenerationRow;
    let mut trials = Vec::new();
    // Each trial's generation statistics without their wall times.
    let mut outcomes: Vec<Vec<GenerationRow>> = Vec::new();
    let mut evaluations = 0;
    for trial in 0..repeats * 2 {
        let dir = std::env::temp_dir().join(format!(
            "modbots-bench-distribution-{}-{trial}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        // Worker processes live as long as this trial.
        let (evaluator, name): (Box<dyn Evaluate>, &str) = if trial % 2 == 0 {
            let local =
                runtime.block_on(LocalProcesses::start(2, 1, None, Duration::from_secs(600)))?;
            (Box::new(local), "workers")
        } else {
            (Box::new(Threads::new(2)), "threads")
        };
        let mut stats = Vec::new();
        let mut simulated = 0;
        let started = Instant::now();
        let summary: anyhow::Result<RunSummary> =
            crate::run::run(config.clone(), &dir, &*evaluator, &Stop::new(), |g, _| {
                simulated += g.evaluations - g.cache_hits;
                stats.push(GenerationRow {
                    wall_seconds: 0.0,
                    ..g.clone()
                });
            });
        let seconds = started.elapsed().as_secs_f64();
        let _ = std::fs::remove_dir_all(&dir);
        summary?;
        evaluations = simulated;
        outcomes.push(stats);
        trials.push(Trial {
            evaluators: name.into(),
            seconds,
            evaluations_per_second: simulated as f64 / seconds,
        });
    }
    let best = |name: &str| {
        trials
            .iter()
            .filter(|t| t.evaluators == name)
            .map(|t| t.evaluations_per_second)
            .fold(0.0, f64::max)
    };
    let identical = outcomes.windows(2).all(|w| w[0] == w[1]);
    Ok(DistributionReport {
        controller: config.controller.to_string(),
        seed: config.seed,
        generations: config.generations,
        evaluations,
        efficiency: best("workers") / best("threads"),
        trials,
        identical,
    })
}
