//! The master's benchmarks.
//!
//! * `modbots bench-scheduler`: how fast the scheduler dispatches jobs to null workers, which
//!   answer each job at once without simulating. In process (links that answer directly), the
//!   figure is the master's own cost per job; over loopback gRPC it adds the transport's: every
//!   job is encoded by the master in the timed part and decoded (and validated) by the null
//!   worker. Over gRPC it measures batched dispatch and one call per job alternately in one
//!   run, since this machine's speed drifts. The store is not involved.
//! * `modbots bench-cluster`: a campaign of many experiments on `modbots serve` with simulated
//!   workers whose jobs sleep ([`cluster`]): slot utilization, the master's jobs per second and
//!   its CPU per job, and the makespan against its bounds.
//! * `modbots bench-distribution`: the same short run on 2 local worker processes (1 thread
//!   each) and on 2 threads in one process, to show what distribution costs.

mod cluster;

pub use cluster::{ClusterOptions, ClusterReport, cluster};

use crate::scheduler::{
    Candidate, Dispatch, Job, Link, Lost, MAX_LOOKAHEAD, Session, WorkerPool, dial,
};
use crate::stop::Stop;
use modbots_common::body::InitialBody;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{ControllerKind, EvalSettings, Evaluation, Genome, ModelVersion, Status};
use modbots_proto::pb::evaluator_server::{Evaluator, EvaluatorServer};
use modbots_proto::{WireGenome, pb};
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Streaming};

/// A worker that decodes every job and answers it at once with a valid result for a body whose
/// modules are all expressed, and fitness 0.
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

/// The null worker's answers to a message of jobs: each job decoded as a real worker decodes
/// it, then answered.
pub(crate) fn null_results(
    request: &pb::EvaluateRequest,
) -> Result<Vec<pb::EvalResult>, tonic::Status> {
    request
        .jobs
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let job = modbots_proto::job_from_proto(i, j)
                .map_err(|e| tonic::Status::invalid_argument(e.to_string()))?;
            let e = null_evaluation(job.genome.module_count());
            Ok(modbots_proto::evaluation_to_proto(&job.id, &e, 0.0))
        })
        .collect()
}

/// An in-process link to a null worker: no transport at all, so only the scheduler is timed.
#[derive(Clone)]
struct NullLink;

/// A [`NullLink`]'s session: answers are ready as soon as jobs are sent.
struct NullSession(VecDeque<(u64, Evaluation)>);

impl Link for NullLink {
    type Session = NullSession;

    async fn open(&mut self) -> Result<NullSession, Lost> {
        Ok(NullSession(VecDeque::new()))
    }
}

impl Session for NullSession {
    fn send(&mut self, jobs: &[Job<'_>]) -> Result<(), Lost> {
        self.0
            .extend(jobs.iter().map(|j| (j.id, null_evaluation(j.modules))));
        Ok(())
    }

    fn cancel(&mut self, ids: &[u64]) {
        self.0.retain(|(id, _)| !ids.contains(id));
    }

    async fn receive(&mut self) -> Result<Vec<(u64, Evaluation)>, Lost> {
        if self.0.is_empty() {
            // Nothing sent is unanswered: nothing will arrive.
            std::future::pending::<()>().await;
        }
        Ok(self.0.drain(..).collect())
    }
}

#[tonic::async_trait]
impl Evaluator for NullWorker {
    type EvaluateStream = ReceiverStream<Result<pb::EvalResult, tonic::Status>>;
    type EvaluateStreamStream = ReceiverStream<Result<pb::EvaluateReply, tonic::Status>>;

    async fn evaluate(
        &self,
        request: Request<pb::EvaluateRequest>,
    ) -> Result<Response<Self::EvaluateStream>, tonic::Status> {
        let results = null_results(&request.into_inner())?;
        let (tx, rx) = tokio::sync::mpsc::channel(results.len().max(1));
        for r in results {
            let _ = tx.send(Ok(r)).await;
        }
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn evaluate_stream(
        &self,
        request: Request<Streaming<pb::EvaluateRequest>>,
    ) -> Result<Response<Self::EvaluateStreamStream>, tonic::Status> {
        let mut requests = request.into_inner();
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        tokio::spawn(async move {
            while let Some(message) = requests.next().await {
                let reply = message
                    .and_then(|m| null_results(&m))
                    .map(|results| pb::EvaluateReply { results });
                let failed = reply.is_err();
                if tx.send(reply).await.is_err() || failed {
                    return;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn info(
        &self,
        _: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, tonic::Status> {
        Ok(info_response("null", self.threads))
    }
}

/// A benchmark worker's answer to `Info`: this build's model version, so that the master takes
/// it, and what it is instead of a version number.
pub(crate) fn info_response(what: &str, threads: u32) -> Response<pb::InfoResponse> {
    Response::new(pb::InfoResponse {
        version: what.into(),
        threads,
        engine_fingerprint: ModelVersion::CURRENT.identity(),
        wire_revision: modbots_proto::WIRE_REVISION,
    })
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
                    modbots_proto::evaluator_server()
                        .add_service(
                            EvaluatorServer::new(make()).max_decoding_message_size(256 << 20),
                        )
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
pub struct Dispatched {
    /// Jobs dispatched and answered.
    pub jobs: usize,
    /// Wall seconds for all jobs (converting the genomes to messages included).
    pub seconds: f64,
    /// Jobs per second.
    pub dispatches_per_second: f64,
}

/// One round of the scheduler benchmark: each way of dispatching once, in this order.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Round {
    /// Against in-process null links: the master's own cost.
    pub in_process: Dispatched,
    /// Over loopback gRPC, one `Evaluate` call per job.
    pub per_job_grpc: Dispatched,
    /// Over loopback gRPC, batched (one `EvaluateStream` call per worker).
    pub batched_grpc: Dispatched,
    /// Batched ÷ one call per job, in this round.
    pub batched_over_per_job: f64,
}

/// The medians over the rounds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Medians {
    /// In process, jobs per second.
    pub in_process: f64,
    /// One call per job, jobs per second.
    pub per_job_grpc: f64,
    /// Batched, jobs per second.
    pub batched_grpc: f64,
    /// Batched ÷ one call per job (the median of the rounds' ratios).
    pub batched_over_per_job: f64,
}

/// The scheduler benchmark's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SchedulerReport {
    /// Null workers.
    pub workers: usize,
    /// Slots (in-flight jobs besides the lookahead) per worker.
    pub slots_per_worker: u32,
    /// Lookahead jobs per worker: `min(slots, MAX_LOOKAHEAD)`.
    pub lookahead_per_worker: usize,
    /// What the jobs are.
    pub genomes: String,
    /// What a job costs to encode and decode, by controller (measured before the rounds, the
    /// median of five passes over the same genomes).
    pub conversion: Vec<Conversion>,
    /// Every round, in the order run.
    pub rounds: Vec<Round>,
    /// The median of each figure over the rounds.
    pub median: Medians,
}

/// What one job costs to put on the wire and take off it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Conversion {
    /// The genomes' controller.
    pub controller: String,
    /// Mean size of an encoded job, bytes.
    pub job_bytes: usize,
    /// The master's part: genome to job message to bytes, µs per job.
    pub encode_us: f64,
    /// The worker's part: bytes to message to validated genome, µs per job.
    pub decode_us: f64,
}

/// Times encoding and decoding `count` random genomes of each controller, [`PASSES`] times
/// over the same genomes, and gives the median pass of each: a first pass also pays for the
/// memory it touches first, which a worker serving jobs has long since mapped.
fn conversions(count: usize) -> anyhow::Result<Vec<Conversion>> {
    use prost::Message;
    /// Passes over the genomes; the median is reported.
    const PASSES: usize = 5;
    let settings = EvalSettings::default();
    ControllerKind::ALL
        .iter()
        .map(|&kind| {
            let genomes = random_genomes(count, &[kind]);
            let (mut encode, mut decode, mut job_bytes) = (Vec::new(), Vec::new(), 0);
            for _ in 0..PASSES {
                let started = Instant::now();
                let bytes: Vec<Vec<u8>> = genomes
                    .iter()
                    .enumerate()
                    .map(|(i, g)| {
                        modbots_proto::job_to_proto(i.to_string(), g, &settings).encode_to_vec()
                    })
                    .collect();
                encode.push(started.elapsed().as_secs_f64());
                let started = Instant::now();
                for (i, b) in bytes.iter().enumerate() {
                    let message = pb::EvalJob::decode(&b[..])?;
                    modbots_proto::job_from_proto(i, &message)?;
                }
                decode.push(started.elapsed().as_secs_f64());
                job_bytes = bytes.iter().map(Vec::len).sum::<usize>() / count;
            }
            let per_job =
                |times: &[f64]| crate::report::stats::percentile(times, 50.0) / count as f64 * 1e6;
            Ok(Conversion {
                controller: kind.to_string(),
                job_bytes,
                encode_us: per_job(&encode),
                decode_us: per_job(&decode),
            })
        })
        .collect()
}

/// `count` random initial genomes of `kinds` in turn.
fn random_genomes(count: usize, kinds: &[ControllerKind]) -> Vec<Genome> {
    (0..count as u64)
        .map(|i| {
            let kind = kinds[i as usize % kinds.len()];
            Genome::random(
                kind,
                &InitialBody::default(),
                &mut Rng::new(1, Stream::Initial { individual: i }),
            )
        })
        .collect()
}

/// Whether a dispatch's timed part includes encoding its genomes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    /// Encoded once in the timed part, as the run loop encodes a new genome: the master's
    /// share of sending jobs over the network.
    Timed,
    /// Encoded before the clock starts: in-process links carry no bytes, so their figure is
    /// the scheduler's alone.
    Untimed,
}

async fn dispatch<L: Link>(
    pool: &WorkerPool<L>,
    genomes: &[Genome],
    encoding: Encoding,
) -> anyhow::Result<Dispatched> {
    let n = genomes.len();
    let encode = || -> Vec<WireGenome> { genomes.iter().map(WireGenome::of).collect() };
    let early = (encoding == Encoding::Untimed).then(encode);
    let started = Instant::now();
    let wires = early.unwrap_or_else(encode);
    let candidates = Candidate::pairs(genomes, &wires);
    let results = pool
        .evaluate_batch(&candidates, EvalSettings::default(), &Stop::new(), 1)
        .await?;
    let seconds = started.elapsed().as_secs_f64();
    anyhow::ensure!(results.len() == n, "lost results");
    Ok(Dispatched {
        jobs: n,
        seconds,
        dispatches_per_second: n as f64 / seconds,
    })
}

/// For `rounds` rounds: dispatches `in_process_jobs` jobs to `workers` in-process null links,
/// then `grpc_jobs` to as many null workers over loopback gRPC one call per job, then the same
/// batched. Every worker has `slots` slots. The jobs are random genomes of `controller`, or of
/// the four controllers in turn.
pub async fn scheduler(
    in_process_jobs: usize,
    grpc_jobs: usize,
    workers: usize,
    slots: u32,
    rounds: usize,
    controller: Option<ControllerKind>,
) -> anyhow::Result<SchedulerReport> {
    let kinds = controller.map_or(ControllerKind::ALL.to_vec(), |k| vec![k]);
    let links = (0..workers)
        .map(|w| (format!("null-{w}"), NullLink, slots as usize))
        .collect();
    let in_process = WorkerPool::with_links(links, Duration::from_secs(30))?;
    let addresses = serve_on_loopback(workers, move || NullWorker { threads: slots });
    let (mut per_job, mut batched) = (Vec::new(), Vec::new());
    for address in &addresses {
        let (link, threads) = dial(address, None).await?;
        per_job.push((
            address.clone(),
            link.clone().dispatching(Dispatch::PerJob),
            threads,
        ));
        batched.push((address.clone(), link, threads));
    }
    let per_job = WorkerPool::with_links(per_job, Duration::from_secs(30))?;
    let batched = WorkerPool::with_links(batched, Duration::from_secs(30))?;
    let (local_genomes, grpc_genomes) = (
        random_genomes(in_process_jobs, &kinds),
        random_genomes(grpc_jobs, &kinds),
    );
    let conversion = conversions(500)?;
    let mut all = Vec::new();
    for _ in 0..rounds.max(1) {
        let in_process = dispatch(&in_process, &local_genomes, Encoding::Untimed).await?;
        let per_job_grpc = dispatch(&per_job, &grpc_genomes, Encoding::Timed).await?;
        let batched_grpc = dispatch(&batched, &grpc_genomes, Encoding::Timed).await?;
        all.push(Round {
            batched_over_per_job: batched_grpc.dispatches_per_second
                / per_job_grpc.dispatches_per_second,
            in_process,
            per_job_grpc,
            batched_grpc,
        });
    }
    let med = |f: fn(&Round) -> f64| {
        crate::report::stats::percentile(&all.iter().map(f).collect::<Vec<_>>(), 50.0)
    };
    let median = Medians {
        in_process: med(|r| r.in_process.dispatches_per_second),
        per_job_grpc: med(|r| r.per_job_grpc.dispatches_per_second),
        batched_grpc: med(|r| r.batched_grpc.dispatches_per_second),
        batched_over_per_job: med(|r| r.batched_over_per_job),
    };
    Ok(SchedulerReport {
        workers,
        slots_per_worker: slots,
        lookahead_per_worker: (slots as usize).min(MAX_LOOKAHEAD),
        genomes: match controller {
            None => "random initial genomes, the four controllers in turn".into(),
            Some(k) => format!("random initial {k} genomes"),
        },
        conversion,
        rounds: all,
        median,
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
