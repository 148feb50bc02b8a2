//! A pool of workers behind links, with fault-tolerant scheduling.
//!
//! Every job is `Pending → InFlight { worker } → Done`. Each worker gets as many jobs in flight
//! as it has threads, plus one queued behind each (see [`Slot`]). A worker that disconnects,
//! errs, misses the deadline or sends a malformed result has produced no result: the job goes
//! back to `Pending` for any worker, so timing never decides a result. A worker that sends a
//! malformed result is quarantined; one that fails is retried with exponential backoff. A
//! `failed` result (the health guard) from a worker of this model version is deterministic and
//! is recorded at once. A job that loses its workers three times is reported, and still only
//! re-dispatched. While no worker is usable an open pool (a service's) waits and says so.
//!
//! Membership can change while a batch goes: [`WorkerPool::add_worker`] connects a worker that
//! registered with `modbots serve` (it gets slots in the batch in progress at once), and
//! [`WorkerPool::remove_worker`] drops one that stopped heartbeating: its jobs in flight go back
//! to the queue at once instead of waiting for the deadline.
//!
//! Every fault is logged with the worker's address (`tracing`, so it reaches stderr and the
//! run's `run.log`).

use super::Evaluate;
use super::grpc::{GrpcLink, dial};
use super::link::{Job, Link, Lost};
use crate::stop::{Stop, Stopped};
use anyhow::bail;
use modbots_common::{EvalSettings, Evaluation, Genome};
use modbots_proto::auth::Token;
use std::collections::{HashSet, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::runtime::Handle;
use tokio::sync::{Notify, watch};

/// One connected worker.
#[derive(Clone)]
struct Worker<L> {
    /// Unique within the pool, never reused.
    id: u64,
    address: String,
    link: L,
    threads: usize,
    /// Set when the worker is removed from the pool.
    gone: Arc<watch::Sender<bool>>,
}

/// A worker as the pool lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Member {
    /// The pool's id for it.
    pub id: u64,
    /// The address it was dialled at.
    pub address: String,
    /// Its evaluation threads.
    pub threads: usize,
}

/// The pool's current workers.
struct Members<L> {
    next_id: u64,
    workers: Vec<Worker<L>>,
}

/// A pool of workers behind links of type `L`: remote gRPC workers unless a benchmark says
/// otherwise.
pub struct WorkerPool<L: Link = GrpcLink> {
    /// The process's runtime, on which batches are scheduled.
    runtime: Handle,
    members: Mutex<Members<L>>,
    /// Bumped whenever a worker joins or leaves, so batches in progress notice.
    changed: watch::Sender<u64>,
    /// Whether workers may still join (a service's pool): then a batch with no usable worker
    /// waits for one instead of failing.
    open: bool,
    deadline: Duration,
}

/// One batch's bookkeeping.
struct State {
    pending: VecDeque<usize>,
    results: Vec<Option<Evaluation>>,
    losses: Vec<u32>,
    remaining: usize,
    /// Ids of the workers quarantined in this batch.
    quarantined: HashSet<u64>,
}

/// A batch shared by its slots.
struct Batch {
    genomes: Vec<Genome>,
    settings: EvalSettings,
    state: Mutex<State>,
    /// Woken when a job goes back to the queue or the batch completes.
    wake: Notify,
    /// Requested when every job is done, so that a slot backing off a failing worker does not
    /// hold the batch up.
    done: Stop,
}

impl WorkerPool {
    /// Connects to every address presenting `token` (if any), checks that each worker runs this
    /// build's model version, and refuses the pool if any does not. No worker joins later.
    pub async fn connect(
        addresses: &[String],
        deadline: Duration,
        token: Option<&Token>,
    ) -> anyhow::Result<WorkerPool> {
        if addresses.is_empty() {
            bail!("no workers given");
        }
        let pool = WorkerPool::blank(Handle::current(), deadline, false);
        for address in addresses {
            pool.add_worker(address, token).await?;
        }
        Ok(pool)
    }

    /// A pool without workers yet, that workers join (a service's): a batch that no worker can
    /// take waits for one to join.
    pub fn open(deadline: Duration) -> WorkerPool {
        WorkerPool::blank(Handle::current(), deadline, true)
    }

    /// Connects a worker, checks its model version and adds it to the pool; batches in progress
    /// start using it at once. Returns its id.
    pub async fn add_worker(&self, address: &str, token: Option<&Token>) -> anyhow::Result<u64> {
        let (link, threads) = dial(address, token).await?;
        Ok(self.insert(address.to_string(), link, threads))
    }
}

impl<L: Link> WorkerPool<L> {
    /// A pool over already made links, each named and with its thread count (for benchmarks
    /// and tests: no model check, as the links are this process's own).
    pub fn with_links(links: Vec<(String, L, usize)>, deadline: Duration) -> anyhow::Result<Self> {
        if links.is_empty() {
            bail!("no workers given");
        }
        let pool = Self::blank(Handle::current(), deadline, false);
        for (address, link, threads) in links {
            pool.insert(address, link, threads);
        }
        Ok(pool)
    }

    fn blank(runtime: Handle, deadline: Duration, open: bool) -> Self {
        WorkerPool {
            runtime,
            members: Mutex::new(Members {
                next_id: 0,
                workers: Vec::new(),
            }),
            changed: watch::channel(0).0,
            open,
            deadline,
        }
    }

    fn insert(&self, address: String, link: L, threads: usize) -> u64 {
        let id = {
            let mut m = self.members.lock().expect("members lock");
            let id = m.next_id;
            m.next_id += 1;
            m.workers.push(Worker {
                id,
                address,
                link,
                threads: threads.max(1),
                gone: Arc::new(watch::channel(false).0),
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

    /// The current workers.
    pub fn members(&self) -> Vec<Member> {
        self.members
            .lock()
            .expect("members lock")
            .workers
            .iter()
            .map(|w| Member {
                id: w.id,
                address: w.address.clone(),
                threads: w.threads,
            })
            .collect()
    }

    /// Total threads over the pool's current workers.
    pub fn threads(&self) -> usize {
        self.members().iter().map(|w| w.threads).sum()
    }

    /// Evaluates every genome; `results[i]` belongs to `genomes[i]`. Fails only when every
    /// worker of a closed pool has been quarantined with jobs still pending, or with [`Stopped`]
    /// once `stop` is requested (the episodes in flight end first).
    ///
    /// Several experiments may call this at once on one pool; this is how `modbots serve` shares
    /// workers. Every call gets `weight` slots on every worker thread (each one running and one
    /// queued job), and a worker takes queued jobs in arrival order, so experiments take turns
    /// job by job in proportion to their weights, whatever their population sizes: a large
    /// experiment cannot starve a small one. The weight never changes a result.
    pub async fn evaluate_batch(
        &self,
        genomes: Vec<Genome>,
        settings: EvalSettings,
        stop: &Stop,
        weight: u32,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let weight = weight.max(1) as usize;
        let n = genomes.len();
        let batch = Arc::new(Batch {
            genomes,
            settings,
            state: Mutex::new(State {
                pending: (0..n).collect(),
                results: vec![None; n],
                losses: vec![0; n],
                remaining: n,
                quarantined: HashSet::new(),
            }),
            wake: Notify::new(),
            done: Stop::new(),
        });
        let deadline = self.deadline;
        let mut tasks = tokio::task::JoinSet::new();
        let mut started = HashSet::new();
        let mut changes = self.changed.subscribe();
        let mut said_waiting = false;
        loop {
            changes.borrow_and_update();
            // Slots for every worker that is new to this batch.
            let workers: Vec<Worker<L>> =
                self.members.lock().expect("members lock").workers.clone();
            let primaries: usize = weight * workers.iter().map(|w| w.threads).sum::<usize>();
            for worker in workers {
                if !started.insert(worker.id) {
                    continue;
                }
                for kind in [Slot::Primary, Slot::Queued { primaries }] {
                    for _ in 0..weight * worker.threads {
                        tasks.spawn(slot(
                            kind,
                            worker.clone(),
                            batch.clone(),
                            deadline,
                            stop.clone(),
                        ));
                    }
                }
            }
            let remaining = batch.state.lock().expect("batch lock").remaining;
            if remaining == 0 || stop.requested() {
                break;
            }
            if tasks.is_empty() {
                // No slot left: every worker has gone or been quarantined.
                if !self.open {
                    break;
                }
                if !said_waiting {
                    tracing::warn!(
                        "no usable worker; waiting for one to join ({remaining} jobs pending)"
                    );
                    said_waiting = true;
                }
                tokio::select! {
                    _ = changes.changed() => {}
                    () = stop.stopped() => {}
                }
                continue;
            }
            tokio::select! {
                _ = changes.changed() => {}
                _ = tasks.join_next() => {}
            }
        }
        while tasks.join_next().await.is_some() {}
        let mut s = batch.state.lock().expect("batch lock");
        if s.remaining > 0 && stop.requested() {
            return Err(Stopped.into());
        }
        if s.remaining > 0 {
            bail!(
                "every worker was quarantined with {} of {n} jobs not done",
                s.remaining
            );
        }
        Ok(s.results
            .iter_mut()
            .map(|r| r.take().expect("every job done"))
            .collect())
    }
}

impl<L: Link> Evaluate for WorkerPool<L> {
    /// Schedules the batch on the process's runtime and waits for it. Called from a run loop's
    /// thread, never from an async task.
    fn evaluate(
        &self,
        genomes: &[&Genome],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>> {
        Weighted(self, 1).evaluate(genomes, settings, stop)
    }

    fn describe(&self) -> String {
        let members = self.members();
        format!(
            "{} workers ({} threads)",
            members.len(),
            members.iter().map(|m| m.threads).sum::<usize>()
        )
    }
}

/// A pool as one experiment of a given weight uses it (see [`WorkerPool::evaluate_batch`]).
pub struct Weighted<'a, L: Link>(pub &'a WorkerPool<L>, pub u32);

impl<L: Link> Evaluate for Weighted<'_, L> {
    fn evaluate(
        &self,
        genomes: &[&Genome],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let Weighted(pool, weight) = *self;
        let owned: Vec<Genome> = genomes.iter().map(|&g| g.clone()).collect();
        pool.runtime
            .block_on(pool.evaluate_batch(owned, settings.clone(), stop, weight))
    }

    fn describe(&self) -> String {
        format!("{} at weight {}", self.0.describe(), self.1)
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
    batch: Arc<Batch>,
    deadline: Duration,
    stop: Stop,
) {
    let mut backoff = Duration::from_millis(100);
    let w = worker.id;
    let mut gone = worker.gone.subscribe();
    loop {
        // Registered before looking at the queue, so a requeue in between is not missed.
        let woken = batch.wake.notified();
        tokio::pin!(woken);
        woken.as_mut().enable();
        let job = {
            let mut s = batch.state.lock().expect("batch lock");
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
            tokio::select! {
                () = woken => continue,
                () = stop.stopped() => return,
                _ = gone.wait_for(|g| *g) => return,
            }
        };
        let job = Job {
            index: i,
            genome: &batch.genomes[i],
            settings: &batch.settings,
        };
        let call = tokio::time::timeout(deadline, worker.link.call(job));
        // A worker removed from the pool gives its job back now, not at the deadline.
        let outcome = tokio::select! {
            outcome = call => Some(outcome),
            _ = gone.wait_for(|g| *g) => None,
        };
        let Some(outcome) = outcome else {
            let mut s = batch.state.lock().expect("batch lock");
            if s.results[i].is_none() {
                s.pending.push_back(i);
                batch.wake.notify_waiters();
            }
            tracing::warn!(
                "worker {} left the pool; job {i} goes back to the queue",
                worker.address
            );
            return;
        };
        // Book the outcome under the lock; the guard must not live across an await.
        let quarantined = {
            let mut s = batch.state.lock().expect("batch lock");
            let lost = match outcome {
                Ok(Ok(e)) => {
                    // Idempotent by job: a job already done keeps its first result.
                    if s.results[i].is_none() {
                        s.results[i] = Some(e);
                        s.remaining -= 1;
                        if s.remaining == 0 {
                            batch.done.request();
                            batch.wake.notify_waiters();
                        }
                    }
                    None
                }
                Ok(Err(Lost::Malformed(why))) => {
                    s.quarantined.insert(w);
                    Some(format!("{why}; quarantined"))
                }
                Ok(Err(Lost::Closed)) => Some("closed the stream without a result".into()),
                Ok(Err(Lost::Failed(why))) => Some(format!("failed: {why}")),
                Err(_) => Some(format!("missed the {}s deadline", deadline.as_secs())),
            };
            match lost {
                None => None,
                Some(why) => {
                    s.pending.push_back(i);
                    s.losses[i] += 1;
                    batch.wake.notify_waiters();
                    tracing::warn!(
                        "worker {} {why}; job {i} goes back to the queue",
                        worker.address
                    );
                    if s.losses[i] == 3 {
                        tracing::warn!(
                            "WARNING: job {i} has lost its worker 3 times; it is still re-dispatched"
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
        tokio::select! {
            () = tokio::time::sleep(backoff) => {}
            () = stop.stopped() => return,
            () = batch.done.stopped() => return,
            _ = gone.wait_for(|g| *g) => return,
        }
        backoff = (backoff * 2).min(Duration::from_secs(30));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::ControllerKind;
    use modbots_common::body::InitialBody;
    use modbots_common::rng::{Rng, Stream};
    use std::collections::HashMap;

    /// A link whose calls wait at a gate, counting the calls in flight per batch (a batch is
    /// told by its settings' `controller_steps`).
    #[derive(Clone)]
    struct GateLink {
        gate: Arc<tokio::sync::Semaphore>,
        in_flight: Arc<Mutex<HashMap<u32, usize>>>,
    }

    impl Link for GateLink {
        async fn call(&mut self, job: Job<'_>) -> Result<Evaluation, Lost> {
            *self
                .in_flight
                .lock()
                .unwrap()
                .entry(job.settings.controller_steps)
                .or_default() += 1;
            let _permit = self.gate.acquire().await.expect("the gate stays open");
            Ok(crate::bench::null_evaluation(job.genome.module_count()))
        }
    }

    fn genomes(count: u64) -> Vec<Genome> {
        (0..count)
            .map(|i| {
                Genome::random(
                    ControllerKind::Sine,
                    &InitialBody::default(),
                    &mut Rng::new(1, Stream::Initial { individual: i }),
                )
            })
            .collect()
    }

    /// Two experiments share one single-threaded worker: the one of weight 3 keeps three times
    /// the jobs in flight (3 running and 3 queued against 1 and 1), and both still get every
    /// result.
    #[test]
    fn a_batch_of_weight_w_keeps_w_times_the_jobs_in_flight() {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        runtime.block_on(async {
            let link = GateLink {
                gate: Arc::new(tokio::sync::Semaphore::new(0)),
                in_flight: Arc::default(),
            };
            let pool = Arc::new(
                WorkerPool::with_links(
                    vec![("gate".into(), link.clone(), 1)],
                    Duration::from_secs(30),
                )
                .unwrap(),
            );
            let batch = |steps: u32, weight: u32| {
                let pool = pool.clone();
                tokio::spawn(async move {
                    let settings = EvalSettings {
                        controller_steps: steps,
                        ..EvalSettings::default()
                    };
                    pool.evaluate_batch(genomes(20), settings, &Stop::new(), weight)
                        .await
                })
            };
            let (heavy, light) = (batch(100, 3), batch(90, 1));
            let counts = || link.in_flight.lock().unwrap().clone();
            for _ in 0..500 {
                if counts().values().sum::<usize>() >= 8 {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            // Nothing more arrives while the gate is shut.
            tokio::time::sleep(Duration::from_millis(50)).await;
            assert_eq!(counts(), HashMap::from([(100, 6), (90, 2)]));
            link.gate.add_permits(1_000);
            assert_eq!(heavy.await.unwrap().unwrap().len(), 20);
            assert_eq!(light.await.unwrap().unwrap().len(), 20);
        });
    }
}
