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
//!
//! Membership can change while a run goes: [`RemotePool::add_worker`] connects a worker that
//! registered with `modbots serve` (it gets slots in the batch in progress at once), and
//! [`RemotePool::remove_worker`] drops one that stopped heartbeating: its jobs in flight go
//! back to the queue at once instead of waiting for the deadline.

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
    /// Unique within the pool, never reused.
    id: u64,
    address: String,
    client: L,
    threads: usize,
    /// Set when the worker is removed from the pool.
    gone: Arc<tokio::sync::watch::Sender<bool>>,
}

/// The pool's current workers.
struct Members<L> {
    next_id: u64,
    workers: Vec<Worker<L>>,
}

/// A pool of workers behind links of type `L`: remote gRPC workers unless a benchmark says
/// otherwise.
pub struct RemotePool<L: Link = Client> {
    runtime: tokio::runtime::Runtime,
    members: Mutex<Members<L>>,
    /// Bumped whenever a worker joins or leaves, so batches in progress notice.
    changed: tokio::sync::watch::Sender<u64>,
    /// Whether workers may still join (a service's pool): then a batch with no usable worker
    /// waits for one instead of failing.
    open: bool,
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
    /// Ids of the workers quarantined in this batch.
    quarantined: std::collections::HashSet<u64>,
}

/// Connects to `address` presenting `token`, and checks its engine fingerprint against this
/// build's. Returns the client and the worker's thread count.
async fn dial(address: &str, token: Option<&Token>) -> anyhow::Result<(Client, usize)> {
    let expected = engine_fingerprint();
    let uri = if address.contains("://") {
        address.to_string()
    } else {
        format!("http://{address}")
    };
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
    Ok((client, info.threads.max(1) as usize))
}

impl RemotePool {
    /// Connects to every address presenting `token` (if any), checks each worker's engine
    /// fingerprint against this build's, and refuses the pool if any differs.
    pub fn connect(
        addresses: &[String],
        deadline: Duration,
        token: Option<&Token>,
    ) -> anyhow::Result<RemotePool> {
        if addresses.is_empty() {
            bail!("no workers given");
        }
        let pool = RemotePool::empty(deadline, false)?;
        for address in addresses {
            pool.add_worker(address, token)?;
        }
        Ok(pool)
    }

    /// A pool without workers yet. An `open` pool (a service's) waits for workers to join
    /// when it has none; a closed one fails a batch that no worker can take.
    pub fn empty(deadline: Duration, open: bool) -> anyhow::Result<RemotePool> {
        RemotePool::blank(deadline, open)
    }

    /// Connects a worker, checks its fingerprint and adds it to the pool; batches in progress
    /// start using it at once. Returns its id. Must not be called from async code (it blocks).
    pub fn add_worker(&self, address: &str, token: Option<&Token>) -> anyhow::Result<u64> {
        let (client, threads) = self.runtime.block_on(dial(address, token))?;
        Ok(self.insert(address.to_string(), client, threads))
    }
}

impl<L: Link> RemotePool<L> {
    /// A pool over already made links, each named and with its thread count (for benchmarks
    /// and tests: no fingerprint check, as the links are this process's own).
    pub fn with_links(links: Vec<(String, L, usize)>, deadline: Duration) -> anyhow::Result<Self> {
        if links.is_empty() {
            bail!("no workers given");
        }
        let pool = Self::blank(deadline, false)?;
        for (address, client, threads) in links {
            pool.insert(address, client, threads);
        }
        Ok(pool)
    }

    /// A pool with no workers over links of type `L`.
    fn blank(deadline: Duration, open: bool) -> anyhow::Result<Self> {
        Ok(RemotePool {
            runtime: scheduler_runtime()?,
            members: Mutex::new(Members {
                next_id: 0,
                workers: Vec::new(),
            }),
            changed: tokio::sync::watch::channel(0).0,
            open,
            deadline,
            stop: Stop::new(),
        })
    }

    fn insert(&self, address: String, client: L, threads: usize) -> u64 {
        let id = {
            let mut m = self.members.lock().expect("members lock");
            let id = m.next_id;
            m.next_id += 1;
            m.workers.push(Worker {
                id,
                address,
                client,
                threads: threads.max(1),
                gone: Arc::new(tokio::sync::watch::channel(false).0),
            });
            id
        };
        self.changed.send_modify(|v| *v += 1);
        id
    }

    /// Drops a worker (it stopped heartbeating): it gets no new job, and its jobs in flight go
    /// back to the queue now. Returns false if it was not in the pool.
    pub fn remove_worker(&self, id: u64) -> bool {
        let removed = {
            let mut m = self.members.lock().expect("members lock");
            let at = m.workers.iter().position(|w| w.id == id);
            at.map(|i| m.workers.remove(i))
        };
        match removed {
            Some(w) => {
                w.gone.send_replace(true);
                self.changed.send_modify(|v| *v += 1);
                true
            }
            None => false,
        }
    }

    /// The current workers: (id, address, threads).
    pub fn workers(&self) -> Vec<(u64, String, usize)> {
        self.members
            .lock()
            .expect("members lock")
            .workers
            .iter()
            .map(|w| (w.id, w.address.clone(), w.threads))
            .collect()
    }

    /// The same pool, dispatching no new job once `stop` is requested.
    pub fn with_stop(mut self, stop: Stop) -> Self {
        self.stop = stop;
        self
    }

    /// Total threads over the pool's current workers.
    pub fn threads(&self) -> usize {
        self.workers().iter().map(|w| w.2).sum()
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
            quarantined: Default::default(),
        }));
        let deadline = self.deadline;
        self.runtime.block_on(async {
            let mut tasks = tokio::task::JoinSet::new();
            let mut started = std::collections::HashSet::new();
            let mut changes = self.changed.subscribe();
            let mut said_waiting = false;
            loop {
                changes.borrow_and_update();
                // Slots for every worker that is new to this batch.
                let workers: Vec<Worker<L>> = self.members.lock().expect("members lock").workers.clone();
                let primaries: usize = workers.iter().map(|w| w.threads).sum();
                for worker in workers {
                    if !started.insert(worker.id) {
                        continue;
                    }
                    // Each worker thread gets a slot, plus one queued job behind it (see `Slot`).
                    for kind in [Slot::Primary, Slot::Queued { primaries }] {
                        for _ in 0..worker.threads {
                            let (worker, shared, jobs) = (worker.clone(), shared.clone(), jobs.clone());
                            tasks.spawn(slot(kind, worker, shared, jobs, deadline, stop.clone()));
                        }
                    }
                }
                let remaining = shared.lock().expect("scheduler lock").remaining;
                if remaining == 0 || stop.requested() {
                    break;
                }
                if tasks.is_empty() {
                    // No slot left: every worker has gone or been quarantined.
                    if !self.open {
                        break;
                    }
                    if !said_waiting {
                        eprintln!("modbots: no usable worker; waiting for one to join ({remaining} jobs pending)");
                        said_waiting = true;
                    }
                    tokio::select! {
                        _ = changes.changed() => {}
                        () = tokio::time::sleep(Duration::from_millis(200)) => {}
                    }
                    continue;
                }
                tokio::select! {
                    _ = changes.changed() => {}
                    _ = tasks.join_next() => {}
                }
            }
            while tasks.join_next().await.is_some() {}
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
    kind: Slot,
    mut worker: Worker<L>,
    shared: Arc<Mutex<Shared>>,
    jobs: Arc<Vec<(pb::EvalJob, usize)>>,
    deadline: Duration,
    stop: Stop,
) {
    let mut backoff = Duration::from_millis(100);
    let w = worker.id;
    let mut gone = worker.gone.subscribe();
    loop {
        let job = {
            let mut s = shared.lock().expect("scheduler lock");
            if s.remaining == 0 || s.quarantined.contains(&w) || stop.requested() || *gone.borrow()
            {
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
        let call = tokio::time::timeout(deadline, worker.client.call(message.clone()));
        // A worker removed from the pool gives its job back now, not at the deadline.
        let outcome = tokio::select! {
            outcome = call => Some(outcome),
            _ = gone.wait_for(|g| *g) => None,
        };
        let Some(outcome) = outcome else {
            let mut s = shared.lock().expect("scheduler lock");
            if s.results[i].is_none() {
                s.pending.push_back(i);
            }
            eprintln!(
                "modbots: worker {} left the pool; job {i} goes back to the queue",
                worker.address
            );
            return;
        };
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
                            s.quarantined.insert(w);
                            Some(format!("sent a malformed result ({why}); quarantined"))
                        }
                    }
                }
                Ok(Ok(Some(r))) => {
                    s.quarantined.insert(w);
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
                    Some(s.quarantined.contains(&w))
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
