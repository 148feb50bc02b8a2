//! Evaluation on remote workers over gRPC, with fault-tolerant scheduling.
//!
//! Every job is `Pending → InFlight { worker } → Done`. Each worker gets as many jobs in flight
//! as it has threads. A worker that disconnects, errs, misses the deadline or sends a malformed
//! result has produced no result: the job goes back to `Pending` for any worker, so timing never
//! decides a result. A worker that sends a malformed result is quarantined; one that fails is
//! retried with exponential backoff. A `failed` result (the health guard) from a worker with
//! the right engine fingerprint is deterministic and is recorded at once. A job that loses its
//! workers three times is reported, and still only re-dispatched. While no worker is usable the
//! run waits and says so.

use crate::stop::{Stop, Stopped};
use crate::wire::{job_to_proto, result_from_proto};
use anyhow::{Context, bail};
use modbots_common::{EvalSettings, Genome};
use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_worker::episode::Evaluation;
use modbots_worker::model::engine_fingerprint;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

/// How the scheduler reaches one worker: one job out, at most one result back. The gRPC
/// client is the real link; benchmarks plug in an in-process one to time the scheduler alone.
pub trait Link: Clone + Send + 'static {
    /// Sends one job and waits for its result (`None`: the worker closed without one).
    fn call(
        &mut self,
        job: pb::EvalJob,
    ) -> impl std::future::Future<Output = Result<Option<pb::EvalResult>, tonic::Status>> + Send;
}

/// The gRPC client to a worker, presenting the master's token.
pub type Client = EvaluatorClient<InterceptedService<Channel, PresentToken>>;

impl Link for Client {
    async fn call(&mut self, job: pb::EvalJob) -> Result<Option<pb::EvalResult>, tonic::Status> {
        let mut stream = self
            .evaluate(pb::EvaluateRequest { jobs: vec![job] })
            .await?
            .into_inner();
        stream.message().await
    }
}

/// One connected worker.
#[derive(Clone)]
struct Worker<L> {
    address: String,
    client: L,
    threads: usize,
}

/// A pool of workers behind links of type `L`: remote gRPC workers unless a benchmark says
/// otherwise.
pub struct RemotePool<L: Link = Client> {
    runtime: tokio::runtime::Runtime,
    workers: Vec<Worker<L>>,
    deadline: Duration,
    stop: Stop,
}

/// The scheduler's runtime: it only waits on links, so one thread leaves the cores to the
/// workers (local ones share this machine).
fn scheduler_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the runtime")
}

struct Shared {
    pending: VecDeque<usize>,
    results: Vec<Option<Evaluation>>,
    losses: Vec<u32>,
    remaining: usize,
    quarantined: Vec<bool>,
}

impl RemotePool {
    /// Connects to every address presenting `token` (if any), checks each worker's engine
    /// fingerprint against this build's, and refuses the pool if any differs.
    pub fn connect(
        addresses: &[String],
        deadline: Duration,
        token: Option<&Token>,
    ) -> anyhow::Result<RemotePool> {
        let runtime = scheduler_runtime()?;
        let expected = engine_fingerprint();
        let workers = runtime.block_on(async {
            let mut workers = Vec::new();
            for address in addresses {
                let uri = if address.contains("://") { address.clone() } else { format!("http://{address}") };
                let channel = Endpoint::from_shared(uri)
                    .with_context(|| format!("bad worker address {address:?}"))?
                    .connect_timeout(Duration::from_secs(10))
                    .tcp_nodelay(true)
                    .connect()
                    .await
                    .with_context(|| format!("cannot connect to worker {address}"))?;
                let mut client = EvaluatorClient::with_interceptor(channel, PresentToken::new(token))
                    .max_decoding_message_size(64 << 20)
                    .max_encoding_message_size(256 << 20);
                let info = match client.info(pb::InfoRequest {}).await {
                    Ok(info) => info.into_inner(),
                    Err(status) if status.code() == tonic::Code::Unauthenticated => bail!(
                        "worker {address} refused this master: {} (give `modbots` the worker's token with --token-file FILE or {})",
                        status.message(),
                        modbots_proto::auth::TOKEN_ENV
                    ),
                    Err(status) => bail!("worker {address}: Info failed: {status}"),
                };
                if info.engine_fingerprint != expected {
                    bail!(
                        "worker {address} runs engine `{}`, this master expects `{expected}`: its results would differ, so it is refused",
                        info.engine_fingerprint
                    );
                }
                workers.push(Worker { address: address.clone(), client, threads: info.threads.max(1) as usize });
            }
            Ok::<_, anyhow::Error>(workers)
        })?;
        if workers.is_empty() {
            bail!("no workers given");
        }
        Ok(RemotePool {
            runtime,
            workers,
            deadline,
            stop: Stop::new(),
        })
    }
}

impl<L: Link> RemotePool<L> {
    /// A pool over already made links, each named and with its thread count (for benchmarks
    /// and tests: no fingerprint check, as the links are this process's own).
    pub fn with_links(links: Vec<(String, L, usize)>, deadline: Duration) -> anyhow::Result<Self> {
        if links.is_empty() {
            bail!("no workers given");
        }
        let workers = links
            .into_iter()
            .map(|(address, client, threads)| Worker {
                address,
                client,
                threads: threads.max(1),
            })
            .collect();
        Ok(RemotePool {
            runtime: scheduler_runtime()?,
            workers,
            deadline,
            stop: Stop::new(),
        })
    }

    /// The same pool, dispatching no new job once `stop` is requested.
    pub fn with_stop(mut self, stop: Stop) -> Self {
        self.stop = stop;
        self
    }

    /// Total threads over the pool.
    pub fn threads(&self) -> usize {
        self.workers.iter().map(|w| w.threads).sum()
    }

    /// Evaluates every genome; `results[i]` belongs to `genomes[i]`. Fails only when every
    /// worker has been quarantined with jobs still pending (no usable worker is left).
    pub fn evaluate(
        &self,
        genomes: &[&Genome],
        settings: &EvalSettings,
    ) -> anyhow::Result<Vec<Evaluation>> {
        self.evaluate_until(genomes, settings, &self.stop)
    }

    /// [`RemotePool::evaluate`], dispatching no new job once `stop` is requested.
    ///
    /// Several threads may call this at once on one pool; this is how `modbots serve` shares
    /// workers between experiments. Every call gets the same slots on every worker thread (one
    /// running, one queued), and a worker takes queued jobs in arrival order, so experiments
    /// take turns job by job whatever their population sizes: a large experiment cannot starve
    /// a small one.
    pub fn evaluate_until(
        &self,
        genomes: &[&Genome],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let jobs: Arc<Vec<(pb::EvalJob, usize)>> = Arc::new(
            genomes
                .iter()
                .enumerate()
                .map(|(i, g)| (job_to_proto(i.to_string(), g, settings), g.module_count()))
                .collect(),
        );
        let shared = Arc::new(Mutex::new(Shared {
            pending: (0..genomes.len()).collect(),
            results: vec![None; genomes.len()],
            losses: vec![0; genomes.len()],
            remaining: genomes.len(),
            quarantined: vec![false; self.workers.len()],
        }));
        let deadline = self.deadline;
        let primaries = self.threads();
        self.runtime.block_on(async {
            let mut tasks = Vec::new();
            for (w, worker) in self.workers.iter().enumerate() {
                // Each worker thread gets a slot, plus one queued job behind it (see `Slot`).
                for kind in [Slot::Primary, Slot::Queued { primaries }] {
                    for _ in 0..worker.threads {
                        let (worker, shared, jobs) = (worker.clone(), shared.clone(), jobs.clone());
                        let stop = stop.clone();
                        tasks.push(tokio::spawn(slot(
                            w, kind, worker, shared, jobs, deadline, stop,
                        )));
                    }
                }
            }
            for t in tasks {
                let _ = t.await;
            }
        });
        let mut s = shared.lock().expect("scheduler lock");
        if s.remaining > 0 && stop.requested() {
            return Err(Stopped.into());
        }
        if s.remaining > 0 {
            bail!(
                "every worker was quarantined with {} of {} jobs not done",
                s.remaining,
                genomes.len()
            );
        }
        Ok(s.results
            .iter_mut()
            .map(|r| r.take().expect("every job done"))
            .collect())
    }
}

/// What a slot is for.
#[derive(Debug, Clone, Copy)]
enum Slot {
    /// Keeps one of a worker's threads busy.
    Primary,
    /// Keeps one more job waiting in the worker behind a primary's, so the worker starts it the
    /// moment a thread frees up. Without it, each job waits for the master and the worker's
    /// network threads to be scheduled on cores busy with episodes: about 2 ms per job, 12 %
    /// of a short-episode run. It stops taking jobs once no more than `primaries` are pending,
    /// so the last jobs of a generation go to idle threads rather than queue behind busy ones.
    Queued {
        /// Primary slots over the pool.
        primaries: usize,
    },
}

/// One in-flight slot of one worker: takes pending jobs one at a time until none is left.
async fn slot<L: Link>(
    w: usize,
    kind: Slot,
    mut worker: Worker<L>,
    shared: Arc<Mutex<Shared>>,
    jobs: Arc<Vec<(pb::EvalJob, usize)>>,
    deadline: Duration,
    stop: Stop,
) {
    let mut backoff = Duration::from_millis(100);
    loop {
        let job = {
            let mut s = shared.lock().expect("scheduler lock");
            if s.remaining == 0 || s.quarantined[w] || stop.requested() {
                return;
            }
            if let Slot::Queued { primaries } = kind
                && s.pending.len() <= primaries
            {
                return;
            }
            s.pending.pop_front()
        };
        let Some(i) = job else {
            // Nothing pending, but jobs are in flight elsewhere and may come back.
            tokio::time::sleep(Duration::from_millis(2)).await;
            continue;
        };
        let (message, modules) = &jobs[i];
        let outcome = tokio::time::timeout(deadline, worker.client.call(message.clone())).await;
        // Book the outcome under the lock; the guard must not live across an await.
        let quarantined = {
            let mut s = shared.lock().expect("scheduler lock");
            let lost = match outcome {
                Ok(Ok(Some(r))) if r.job_id == message.job_id => {
                    match result_from_proto(&r, *modules) {
                        Ok(e) => {
                            // Idempotent by job id: a job already done keeps its first result.
                            if s.results[i].is_none() {
                                s.results[i] = Some(e);
                                s.remaining -= 1;
                            }
                            None
                        }
                        Err(why) => {
                            s.quarantined[w] = true;
                            Some(format!("sent a malformed result ({why}); quarantined"))
                        }
                    }
                }
                Ok(Ok(Some(r))) => {
                    s.quarantined[w] = true;
                    Some(format!(
                        "answered job {} with job {}; quarantined",
                        message.job_id, r.job_id
                    ))
                }
                Ok(Ok(None)) => Some("closed the stream without a result".into()),
                Ok(Err(status)) => Some(format!("failed: {status}")),
                Err(_) => Some(format!("missed the {}s deadline", deadline.as_secs())),
            };
            match lost {
                None => None,
                Some(why) => {
                    s.pending.push_back(i);
                    s.losses[i] += 1;
                    eprintln!(
                        "modbots: worker {} {why}; job {i} goes back to the queue",
                        worker.address
                    );
                    if s.losses[i] == 3 {
                        eprintln!(
                            "modbots: WARNING: job {i} has lost its worker 3 times; it is still re-dispatched"
                        );
                    }
                    if s.quarantined.iter().all(|&q| q) {
                        eprintln!(
                            "modbots: every worker is quarantined; the run waits for a worker (restart the workers and the run)"
                        );
                    }
                    Some(s.quarantined[w])
                }
            }
        };
        match quarantined {
            None => {
                backoff = Duration::from_millis(100);
                continue;
            }
            Some(true) => return,
            Some(false) => {}
        }
        // Back off before trying this worker again (tonic re-dials a lost connection lazily).
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(Duration::from_secs(30));
    }
}
