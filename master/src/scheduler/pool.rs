//! A pool of workers behind links, with fault-tolerant scheduling.
//!
//! Every job is `Pending → InFlight { worker } → Done`. For each batch, every worker is fed by
//! one task over one session of its link (batched dispatch: one gRPC call, many jobs per
//! message; see [`Feeder`]). It keeps as many jobs in flight as the worker has slots, plus a
//! lookahead of queued ones, and the worker holds no more than that over all batches together
//! (its capacity, see [`WorkerPool::evaluate_batch`]). A worker whose session disconnects, errs, misses the deadline or
//! sends a malformed result has produced no result for its jobs in flight: they go back to
//! `Pending` for any worker, so timing never decides a result. A worker that sends a malformed
//! result is quarantined; one that fails is retried with exponential backoff. A
//! `failed` result (the health guard) from a worker of this model version is deterministic and
//! is recorded at once. A job that loses its workers three times is reported, and still only
//! re-dispatched. While no worker is usable an open pool (a service's) waits and says so.
//!
//! **Stragglers.** Once no job is queued and the batch waits on a few jobs ([`REISSUE_FEW`], or
//! an eighth of the batch), a feeder with an idle slot dispatches again a job
//! that has been in flight elsewhere for [`REISSUE_AFTER_MEDIANS`] times the batch's median
//! (and at least [`REISSUE_MIN_AGE`]): a slow or stalled worker then holds its generation up
//! for little longer than a typical job. A job has at most two copies in flight, never two on
//! one worker. The first result is booked. When the second arrives while the batch is still
//! going it is compared with it bit for bit: equal, nothing changes; different, both workers
//! are quarantined, the result is withdrawn and the job is evaluated again, and it is logged as
//! an error, so a result is never silently chosen between two that disagree.
//!
//! Membership can change while a batch goes: [`WorkerPool::add_worker`] connects a worker that
//! registered with `modbots serve` (it gets slots in the batch in progress at once), and
//! [`WorkerPool::remove_worker`] drops one that stopped heartbeating: its jobs in flight go back
//! to the queue at once instead of waiting for the deadline.
//!
//! Every fault is logged with the worker's address (`tracing`, so it reaches stderr and the
//! run's `run.log`).

use super::grpc::{GrpcLink, dial};
use super::link::{Job, Link, Lost, Session};
use super::{Candidate, Evaluate};
use crate::stop::{Stop, Stopped};
use anyhow::bail;
use modbots_common::{EvalSettings, Evaluation};
use modbots_proto::WireGenome;
use modbots_proto::auth::Token;
use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::runtime::Handle;
use tokio::sync::{Notify, OwnedSemaphorePermit, Semaphore, TryAcquireError, watch};

/// One connected worker, shared (behind an `Arc`) by the pool and the feeders of every batch
/// on it, so that a batch starting on every worker copies nothing of them.
struct Worker<L> {
    /// Unique within the pool, never reused.
    id: u64,
    address: String,
    link: L,
    threads: usize,
    /// Set when the worker is removed from the pool.
    gone: Arc<watch::Sender<bool>>,
    /// The jobs it may hold at once over every batch: [`capacity_of`] its threads. Each job
    /// sent holds a permit until it is answered or given back, so that a worker shared by many
    /// experiments queues no more than one experiment alone would give it, and the rest wait
    /// in the master, for whichever worker frees a thread first.
    capacity: Arc<Semaphore>,
    /// What it has done, over every batch.
    tally: Arc<Tally>,
    /// How slowly it answers, over every batch.
    pace: Arc<Pace>,
    joined: Instant,
}

/// How slowly a worker answers, over every batch it served: a moving average of its jobs' times
/// in flight, each divided by its batch's median at the time (at least
/// [`PACE_UNIT_FLOOR`]). A worker of ordinary speed stays near 1 however the master or the
/// network lags, since every worker's times stretch alike; one of a tenth the speed goes to
/// about 10. A batch waiting on many jobs re-issues only those held by a slow worker (at or
/// above [`SLOW_PACE`]; see [`State::stragglers`]).
#[derive(Debug)]
struct Pace(AtomicU64);

impl Default for Pace {
    fn default() -> Self {
        Pace(AtomicU64::new(1f64.to_bits()))
    }
}

impl Pace {
    fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }

    /// Adds one job's time in flight in batch medians; true when the worker became slow with
    /// it. (Each worker's answers are booked by one session at a time, so updates rarely race;
    /// one lost to a race costs nothing.)
    fn record(&self, medians: f64) -> bool {
        let old = self.get();
        let new = old + (medians - old) * PACE_WEIGHT;
        self.0.store(new.to_bits(), Ordering::Relaxed);
        old < SLOW_PACE && new >= SLOW_PACE
    }

    fn slow(&self) -> bool {
        self.get() >= SLOW_PACE
    }
}

/// A worker's counts over its life in the pool (the dashboard's workers page).
#[derive(Debug, Default)]
struct Tally {
    /// Jobs it answered.
    answered: AtomicU64,
    /// Of those, evaluations the health guard failed.
    failed: AtomicU64,
    /// Sessions lost (a broken connection, a missed deadline, a malformed answer).
    lost: AtomicU64,
}

/// The jobs a worker of `threads` threads may hold at once: one per thread, plus a lookahead
/// of as many (at most [`MAX_LOOKAHEAD`]).
fn capacity_of(threads: usize) -> usize {
    threads + threads.min(MAX_LOOKAHEAD)
}

/// A worker as the pool lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    /// The pool's id for it.
    pub id: u64,
    /// The address it was dialled at.
    pub address: String,
    /// Its evaluation threads.
    pub threads: usize,
    /// Jobs it answered since it joined.
    pub answered: u64,
    /// Of those, evaluations that failed (the health guard's verdicts, results all the same).
    pub failed: u64,
    /// Sessions with it that were lost, each putting its unanswered jobs back in the queue.
    pub lost: u64,
    /// Its pace: its jobs' recent times in flight in units of their batches' median (about 1 for
    /// a worker as fast as the rest; 1 until it has answered).
    pub pace: f64,
    /// Whether the pace makes it slow: its late jobs are re-issued however many a batch waits
    /// on, and it takes no straggler copies.
    pub slow: bool,
    /// How long ago it joined.
    pub joined: Duration,
}

/// The pool's current workers.
struct Members<L> {
    next_id: u64,
    workers: Vec<Arc<Worker<L>>>,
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
    /// Per job: its copies in flight (at most 2, the second a straggler's re-issue).
    copies: Vec<u8>,
    /// Per job: when the copy in flight longest was sent (None while none is).
    since: Vec<Option<Instant>>,
    /// Per job: the worker its first copy in flight went to.
    holder: Vec<Option<u64>>,
    /// Per job: the worker whose result is booked.
    booked_by: Vec<Option<u64>>,
    /// The address of every worker feeding the batch, by id (for messages).
    names: HashMap<u64, String>,
    /// The pace of every worker feeding the batch, by id.
    paces: HashMap<u64, Arc<Pace>>,
    /// How long each answered job was in flight, for the straggler threshold.
    answered_after: RunningMedian,
}

/// The median of a growing list of durations, kept as it grows: the straggler threshold and
/// every answer's pace need it. Taken from a copy of the list at each answer, it cost time
/// quadratic in a batch: with `modbots bench-scheduler`'s batches of 20,000 jobs, which one
/// call per job answers one at a time, it halved that way's rate (docs/proto.md, "Speed").
#[derive(Debug, Default)]
struct RunningMedian {
    /// The smaller half: `len() / 2` values.
    lower: std::collections::BinaryHeap<Duration>,
    /// The larger half, its smallest first; its first value is the median.
    upper: std::collections::BinaryHeap<std::cmp::Reverse<Duration>>,
}

impl RunningMedian {
    fn len(&self) -> usize {
        self.lower.len() + self.upper.len()
    }

    fn push(&mut self, d: Duration) {
        use std::cmp::Reverse;
        match self.upper.peek() {
            Some(&Reverse(least)) if d < least => self.lower.push(d),
            _ => self.upper.push(Reverse(d)),
        }
        let half = self.len() / 2;
        while self.lower.len() > half {
            let d = self.lower.pop().expect("not empty");
            self.upper.push(Reverse(d));
        }
        while self.lower.len() < half {
            let Reverse(d) = self.upper.pop().expect("not empty");
            self.lower.push(d);
        }
    }

    /// The value at index `len() / 2` of the sorted list (None while empty).
    fn median(&self) -> Option<Duration> {
        self.upper.peek().map(|r| r.0)
    }
}

impl State {
    fn new(n: usize) -> State {
        State {
            pending: (0..n).collect(),
            results: vec![None; n],
            losses: vec![0; n],
            remaining: n,
            quarantined: HashSet::new(),
            copies: vec![0; n],
            since: vec![None; n],
            holder: vec![None; n],
            booked_by: vec![None; n],
            names: HashMap::new(),
            paces: HashMap::new(),
            answered_after: RunningMedian::default(),
        }
    }

    /// Withdraws every result booked from one of `workers` and returns how many: the workers
    /// of a disagreement keep no result in the batch, whichever of them was wrong (the batches
    /// before it are committed). Each job goes back to the queue unless a copy of it is still
    /// in flight, which then gives it back or answers it.
    fn withdraw_results_of(&mut self, workers: &[u64]) -> usize {
        let mut withdrawn = 0;
        for i in 0..self.results.len() {
            if self.booked_by[i].is_some_and(|w| workers.contains(&w)) {
                self.booked_by[i] = None;
                self.results[i] = None;
                self.remaining += 1;
                if self.copies[i] == 0 {
                    self.pending.push_back(i);
                }
                withdrawn += 1;
            }
        }
        withdrawn
    }

    /// A worker's address, for messages.
    fn name(&self, worker: Option<u64>) -> &str {
        worker
            .and_then(|w| self.names.get(&w))
            .map_or("?", String::as_str)
    }

    /// How long a job must have been in flight to be a straggler: [`REISSUE_AFTER_MEDIANS`]
    /// times the median of the answered jobs (None until [`REISSUE_MIN_ANSWERED`] are).
    fn straggler_age(&self) -> Option<Duration> {
        Some((self.median_answer()? * REISSUE_AFTER_MEDIANS).max(REISSUE_MIN_AGE))
    }

    /// The median time in flight of the answered jobs (None until [`REISSUE_MIN_ANSWERED`]
    /// are).
    fn median_answer(&self) -> Option<Duration> {
        if self.answered_after.len() < REISSUE_MIN_ANSWERED {
            return None;
        }
        self.answered_after.median()
    }

    /// Whether worker `id` is slow ([`Pace`]).
    fn slow(&self, id: Option<u64>) -> bool {
        id.and_then(|w| self.paces.get(&w))
            .is_some_and(|p| p.slow())
    }

    /// With nothing queued: the stragglers a feeder holding `held` may take now (oldest first,
    /// at most `room`), and when the next one will be old enough.
    fn stragglers(&self, held: &Held, room: usize, now: Instant) -> (Vec<usize>, Option<Instant>) {
        // A generation waiting on a few jobs re-issues any that are late. When many are late
        // at once, the cause is rarely a slow worker (rather the master itself lagging behind
        // its results, or a lost node, which the deadline and the heartbeats handle), and
        // copies would only add load: `modbots bench-cluster` with an overloaded master ran
        // 32 % more jobs than individuals before this rule. Then only the late jobs of workers
        // known to be slow are re-issued: a slow worker can hold more of a batch than the few
        // (its threads and lookahead), and one run in five of a cluster with one slow worker
        // in 64 took 30-50 % longer waiting for it (docs/campaign.md).
        let few = REISSUE_FEW.max(self.results.len() / 8);
        if room == 0 || !self.pending.is_empty() {
            return (Vec::new(), None);
        }
        let only_slow = self.remaining > few;
        // Most of a batch's life no worker is slow: one look at the paces of the batch's
        // workers spares a lookup per job (this scan was 3.7 % of the master's CPU in
        // `modbots bench-cluster`, which calls it whenever a feeder looks for work).
        if only_slow
            && !(self.paces.values().any(|p| p.slow()) && self.holder.iter().any(|&h| self.slow(h)))
        {
            return (Vec::new(), None);
        }
        let Some(age) = self.straggler_age() else {
            return (Vec::new(), None);
        };
        let mut ripe = Vec::new();
        let mut next: Option<Instant> = None;
        for (i, since) in self.since.iter().enumerate() {
            let Some(since) = *since else { continue };
            if self.results[i].is_some()
                || self.copies[i] != 1
                || held.jobs.contains_key(&i)
                || (only_slow && !self.slow(self.holder[i]))
            {
                continue;
            }
            let due = since + age;
            if due <= now {
                ripe.push((since, i));
            } else {
                next = Some(next.map_or(due, |n| n.min(due)));
            }
        }
        ripe.sort_unstable();
        ripe.truncate(room);
        (ripe.into_iter().map(|(_, i)| i).collect(), next)
    }
}

/// A job's genome as a batch holds it.
struct BatchGenome {
    /// As it travels (shared with the caller's, not copied).
    wire: WireGenome,
    /// Its module count, which a result is checked against.
    modules: usize,
}

/// A batch shared by its slots.
struct Batch {
    genomes: Vec<BatchGenome>,
    settings: EvalSettings,
    state: Mutex<State>,
    /// Woken when a job goes back to the queue or the batch completes.
    wake: Notify,
    /// Requested when every job is done, so that a feeder backing off a failing worker does
    /// not hold the batch up.
    done: Stop,
    /// Slots over the pool's current workers (weight × threads): while no more jobs than this
    /// are pending, no worker takes lookahead jobs.
    slots: AtomicUsize,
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
        let threads = threads.max(1);
        let id = {
            let mut m = self.members.lock().expect("members lock");
            let id = m.next_id;
            m.next_id += 1;
            m.workers.push(Arc::new(Worker {
                id,
                address,
                link,
                threads,
                gone: Arc::new(watch::channel(false).0),
                capacity: Arc::new(Semaphore::new(capacity_of(threads))),
                tally: Arc::default(),
                pace: Arc::default(),
                joined: Instant::now(),
            }));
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
                answered: w.tally.answered.load(Ordering::Relaxed),
                failed: w.tally.failed.load(Ordering::Relaxed),
                lost: w.tally.lost.load(Ordering::Relaxed),
                pace: w.pace.get(),
                slow: w.pace.slow(),
                joined: w.joined.elapsed(),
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
    /// workers. A worker holds at most its threads plus a lookahead of jobs over all calls
    /// (its capacity); a call that finds it full queues for its next free permits, and calls
    /// take turns, `weight` jobs a turn (at most the worker's capacity), so experiments share
    /// in proportion to their weights, whatever their population sizes: a large experiment
    /// cannot starve a small one, and jobs wait in the master for the first free thread rather
    /// than in one worker's queue. A call alone on the pool uses every worker's whole capacity.
    /// The weight never changes a result.
    pub async fn evaluate_batch(
        &self,
        genomes: &[Candidate<'_>],
        settings: EvalSettings,
        stop: &Stop,
        weight: u32,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let weight = weight.max(1) as usize;
        let n = genomes.len();
        let batch = Arc::new(Batch {
            genomes: genomes
                .iter()
                .map(|c| BatchGenome {
                    wire: c.wire.clone(),
                    modules: c.genome.module_count(),
                })
                .collect(),
            settings,
            state: Mutex::new(State::new(n)),
            wake: Notify::new(),
            done: Stop::new(),
            slots: AtomicUsize::new(0),
        });
        let deadline = self.deadline;
        let mut tasks = tokio::task::JoinSet::new();
        let mut started = HashSet::new();
        let mut changes = self.changed.subscribe();
        let mut said_waiting = false;
        // Whether the pool's members may have changed since they were last looked at (a feeder
        // ending alone does not change them: its worker stays started).
        let mut members_changed = true;
        loop {
            if members_changed {
                changes.borrow_and_update();
                members_changed = false;
                // A feeder for every worker that is new to this batch.
                let workers: Vec<Arc<Worker<L>>> =
                    self.members.lock().expect("members lock").workers.clone();
                let slots: usize = weight * workers.iter().map(|w| w.threads).sum::<usize>();
                batch.slots.store(slots, Ordering::Relaxed);
                for worker in workers {
                    if started.insert(worker.id) {
                        let feeder =
                            Feeder::new(worker, weight, batch.clone(), deadline, stop.clone());
                        tasks.spawn(feeder.run());
                    }
                }
            }
            let remaining = batch.state.lock().expect("batch lock").remaining;
            if remaining == 0 || stop.requested() {
                break;
            }
            if tasks.is_empty() {
                // No feeder left: every worker has gone or been quarantined.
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
                    _ = changes.changed() => members_changed = true,
                    () = stop.stopped() => {}
                }
                continue;
            }
            tokio::select! {
                _ = changes.changed() => members_changed = true,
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
        genomes: &[Candidate<'_>],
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
        genomes: &[Candidate<'_>],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let Weighted(pool, weight) = *self;
        pool.runtime
            .block_on(pool.evaluate_batch(genomes, settings.clone(), stop, weight))
    }

    fn describe(&self) -> String {
        format!("{} at weight {}", self.0.describe(), self.1)
    }
}

/// The most jobs a worker holds beyond one per slot. Lookahead jobs wait in the worker so that
/// a thread that finishes an episode starts the next at once, instead of waiting for the
/// master and the worker's network threads to be scheduled on cores busy with episodes (about
/// 2 ms per job, 12 % of a short-episode run, before there was a lookahead).
pub const MAX_LOOKAHEAD: usize = 16;

/// A job in flight this many times the batch's median is a straggler, dispatched again to an
/// idle slot elsewhere once nothing is queued.
pub const REISSUE_AFTER_MEDIANS: u32 = 2;
/// ... but never before it has been in flight this long (null workers and tiny test episodes
/// answer in microseconds; re-issuing those would only add messages).
pub const REISSUE_MIN_AGE: Duration = Duration::from_millis(100);
/// Answered jobs needed before the median is trusted.
const REISSUE_MIN_ANSWERED: usize = 5;
/// Stragglers are re-issued only while a batch waits on at most this many jobs (or an eighth
/// of it, if more), unless a slow worker holds them.
pub const REISSUE_FEW: usize = 4;
/// A worker whose [`Pace`] reaches this many batch medians is slow. Ordinary workers stay near
/// 1 (a job in flight waits behind at most a thread's worth of lookahead); a worker a tenth the
/// speed of the rest goes to about 10.
const SLOW_PACE: f64 = 4.0;
/// Each answer's weight in a worker's [`Pace`]: a slow worker is recognized after a few
/// answers, and one that recovers after a few more.
const PACE_WEIGHT: f64 = 0.25;
/// Times in flight are divided by at least this much: with episodes of microseconds (null
/// workers, tiny tests) a fast worker would otherwise look many medians slow for a network
/// hiccup. It is half of [`REISSUE_MIN_AGE`], the shortest a straggler waits at twice the
/// median.
const PACE_UNIT_FLOOR: Duration = Duration::from_millis(50);

/// What ended a session.
enum Ended {
    /// The batch is done, stopped, or the worker was quarantined: the feeder ends.
    Finished,
    /// The session holds nothing and has nothing to send: the feeder waits for work.
    Idle,
    /// The worker was removed from the pool.
    Gone,
    /// The session produced no result for its jobs in flight; why, and whether the worker is
    /// quarantined for it.
    Lost { why: String, quarantine: bool },
}

impl From<Lost> for Ended {
    /// How a loss is logged, and whether it quarantines the worker.
    fn from(lost: Lost) -> Ended {
        let (why, quarantine) = match lost {
            Lost::Malformed(why) => (why, true),
            Lost::Closed => ("closed the stream without a result".into(), false),
            Lost::Failed(why) => (format!("failed: {why}"), false),
        };
        Ended::Lost { why, quarantine }
    }
}

/// Permits of a worker's capacity ([`Worker::capacity`]): one for every job a session holds,
/// and those a feeder has acquired and not used yet. Dropped permits go back to the worker's
/// capacity, to the feeder (of any batch) that has waited longest.
#[derive(Default)]
struct Permits(Option<OwnedSemaphorePermit>);

impl Permits {
    fn count(&self) -> usize {
        self.0.as_ref().map_or(0, OwnedSemaphorePermit::num_permits)
    }

    fn add(&mut self, more: Permits) {
        match (&mut self.0, more.0) {
            (Some(p), Some(q)) => p.merge(q),
            (held @ None, q) => *held = q,
            (Some(_), None) => {}
        }
    }

    /// Splits `n` permits off (all of them if fewer are held).
    fn take(&mut self, n: usize) -> Permits {
        if n == 0 {
            Permits::default()
        } else if n >= self.count() {
            Permits(self.0.take())
        } else {
            Permits(self.0.as_mut().and_then(|p| p.split(n)))
        }
    }

    /// Up to `n` of `capacity`'s free permits, without waiting. Free means not owed to a
    /// waiting feeder: a permit given back goes to the longest waiter first.
    fn try_acquire(capacity: &Arc<Semaphore>, n: usize) -> Permits {
        loop {
            let free = capacity.available_permits().min(n);
            if free == 0 {
                return Permits::default();
            }
            match capacity.clone().try_acquire_many_owned(free as u32) {
                Ok(p) => return Permits(Some(p)),
                // Another feeder took some in between: look again.
                Err(TryAcquireError::NoPermits) => {}
                Err(TryAcquireError::Closed) => return Permits::default(),
            }
        }
    }
}

/// A feeder's place in the queue for a full worker's capacity. It is kept across the feeder's
/// other wake-ups, so that the feeder keeps its turn.
type Acquiring = std::pin::Pin<Box<dyn std::future::Future<Output = Permits> + Send>>;

/// Queues for `n` permits of `capacity`.
fn acquire(capacity: &Arc<Semaphore>, n: usize) -> Acquiring {
    let capacity = capacity.clone();
    Box::pin(async move { Permits(capacity.acquire_many_owned(n as u32).await.ok()) })
}

/// The permits `waiting` was queued for, once they are there (never without a queued request).
/// Cancel-safe: dropped early, the request keeps its place.
async fn acquired(waiting: &mut Option<Acquiring>) -> Permits {
    let Some(request) = waiting.as_mut() else {
        return std::future::pending().await;
    };
    let permits = request.await;
    *waiting = None;
    permits
}

/// The jobs a session holds, and the order they were sent in, so that the oldest (whose
/// deadline comes first) is found without scanning them all on every result.
#[derive(Default)]
struct Held {
    /// Each job held, with when it was sent.
    jobs: HashMap<usize, Instant>,
    /// In the order sent; answered jobs are dropped from the front lazily.
    sent: VecDeque<(usize, Instant)>,
    /// One permit of the worker's capacity per job held.
    permits: Permits,
}

impl Held {
    fn len(&self) -> usize {
        self.jobs.len()
    }

    /// Holds `job`, sent `at`, with its `permit`.
    fn insert(&mut self, job: usize, at: Instant, permit: Permits) {
        self.jobs.insert(job, at);
        self.sent.push_back((job, at));
        self.permits.add(permit);
    }

    /// Drops an answered job and gives its permit back; when it was sent.
    fn remove(&mut self, job: usize) -> Option<Instant> {
        let sent = self.jobs.remove(&job);
        if sent.is_some() {
            drop(self.permits.take(1));
        }
        sent
    }

    /// When the oldest job still held was sent.
    fn oldest(&mut self) -> Option<Instant> {
        while let Some(&(job, at)) = self.sent.front() {
            if self.jobs.get(&job) == Some(&at) {
                return Some(at);
            }
            self.sent.pop_front();
        }
        None
    }
}

/// What a feeder takes from its batch at one time.
struct Taken {
    /// The jobs to send now.
    jobs: Vec<usize>,
    /// When the next straggler will be old enough to re-issue.
    next: Option<Instant>,
    /// How many more it would have taken had the worker had room for them.
    short: usize,
}

/// Feeds one worker a batch's jobs over one session at a time, until no job is left for it.
///
/// Keeps `slots` jobs in flight, plus a lookahead of up to `slots` (at most [`MAX_LOOKAHEAD`])
/// taken only from the jobs beyond what the pool's slots would take: the last jobs of a
/// generation go to idle threads rather than queue behind busy ones. An idle slot is filled at
/// once; over a link that packs jobs into messages, the lookahead is topped up once half of it
/// has been taken by the worker, so jobs go out several to a message while the worker always has
/// some queued.
///
/// Every job sent also holds a permit of the worker's capacity, which all batches share (see
/// [`Worker::capacity`]): with many experiments, a worker holds no more than its threads plus a
/// lookahead, and the batches waiting for it take turns, `weight` jobs a turn. A session is
/// opened only when there is a job and room for it, and closed when it holds nothing.
///
/// When a session is lost, its unanswered jobs go back to the queue, and the worker is tried
/// again after a backoff (doubling from 100 ms to 30 s) unless quarantined.
struct Feeder<L: Link> {
    worker: Arc<Worker<L>>,
    slots: usize,
    lookahead: usize,
    /// Permits asked for at a time while the worker is full.
    weight: usize,
    batch: Arc<Batch>,
    deadline: Duration,
    stop: Stop,
    gone: watch::Receiver<bool>,
    backoff: Duration,
}

impl<L: Link> Feeder<L> {
    fn new(
        worker: Arc<Worker<L>>,
        weight: usize,
        batch: Arc<Batch>,
        deadline: Duration,
        stop: Stop,
    ) -> Self {
        {
            let mut s = batch.state.lock().expect("batch lock");
            s.names.insert(worker.id, worker.address.clone());
            s.paces.insert(worker.id, worker.pace.clone());
        }
        let slots = weight * worker.threads;
        Feeder {
            gone: worker.gone.subscribe(),
            worker,
            slots,
            lookahead: slots.min(MAX_LOOKAHEAD),
            weight,
            batch,
            deadline,
            stop,
            backoff: Duration::from_millis(100),
        }
    }

    /// The most jobs a session holding `held` may still take.
    fn room(&self, held: usize) -> usize {
        (self.slots + self.lookahead).saturating_sub(held)
    }

    /// How many straggler copies the worker may take with `idle` slots idle: none while it is
    /// slow itself, since they would be late again.
    fn straggler_room(&self, idle: usize) -> usize {
        if self.worker.pace.slow() { 0 } else { idle }
    }

    /// Permits to queue for when `short` more are wanted and the worker is full.
    fn turn(&self, short: usize) -> usize {
        short
            .min(self.weight)
            .min(capacity_of(self.worker.threads))
            .max(1)
    }

    async fn run(mut self) {
        loop {
            let Some(permits) = self.wait_for_work().await else {
                return;
            };
            // Its own handle on the worker's link (clones share the connection).
            let mut link = self.worker.link.clone();
            let opened = tokio::select! {
                opened = link.open() => opened,
                () = self.stop.stopped() => return,
                () = self.batch.done.stopped() => return,
                _ = self.gone.wait_for(|g| *g) => return,
            };
            let mut held = Held::default();
            // Dropping the session at the end of the arm abandons what the worker still holds.
            let ended = match opened {
                Ok(mut session) => self.converse(&mut session, &mut held, permits).await,
                Err(lost) => lost.into(),
            };
            let again = self.give_back(&held, &ended);
            // Its permits go back to the worker's capacity before any backoff.
            drop(held);
            if !again {
                return;
            }
            if matches!(ended, Ended::Idle) {
                continue;
            }
            // Back off before trying this worker again (tonic re-dials a lost connection
            // lazily).
            tokio::select! {
                () = tokio::time::sleep(self.backoff) => {}
                () = self.stop.stopped() => return,
                () = self.batch.done.stopped() => return,
                _ = self.gone.wait_for(|g| *g) => return,
            }
            self.backoff = (self.backoff * 2).min(Duration::from_secs(30));
        }
    }

    /// Waits until a job is pending (or a straggler is ripe) and the worker has room for it;
    /// returns the permits for it (a session is opened only then). None when the feeder should
    /// end instead.
    async fn wait_for_work(&mut self) -> Option<Permits> {
        let capacity = self.worker.capacity.clone();
        let mut waiting: Option<Acquiring> = None;
        let mut permits = Permits::default();
        loop {
            let woken = self.batch.wake.notified();
            tokio::pin!(woken);
            woken.as_mut().enable();
            let next = {
                let s = self.batch.state.lock().expect("batch lock");
                if s.remaining == 0
                    || s.quarantined.contains(&self.worker.id)
                    || self.stop.requested()
                    || *self.gone.borrow()
                {
                    return None;
                }
                let room = self.straggler_room(self.slots);
                let (ripe, next) = s.stragglers(&Held::default(), room, Instant::now());
                let work = (s.pending.len() + ripe.len()).min(self.room(0));
                if work == 0 {
                    // Nothing to wait for room for.
                    waiting = None;
                    permits = Permits::default();
                } else {
                    let more = work.saturating_sub(permits.count());
                    permits.add(Permits::try_acquire(&capacity, more));
                    if permits.count() > 0 {
                        return Some(permits);
                    }
                    if waiting.is_none() {
                        waiting = Some(acquire(&capacity, self.turn(work)));
                    }
                }
                next
            };
            tokio::select! {
                () = woken => {}
                () = sleep_until(next) => {}
                p = acquired(&mut waiting) => permits.add(p),
                () = self.stop.stopped() => return None,
                () = self.batch.done.stopped() => return None,
                _ = self.gone.wait_for(|g| *g) => return None,
            }
        }
    }

    /// Puts the jobs a session left unanswered back in the queue and logs why. True when the
    /// worker is to be tried again.
    fn give_back(&self, held: &Held, ended: &Ended) -> bool {
        let mut s = self.batch.state.lock().expect("batch lock");
        // A job goes back unless it is done or its other copy is still in flight.
        let mut back = Vec::new();
        for &i in held.jobs.keys() {
            s.copies[i] = s.copies[i].saturating_sub(1);
            if s.copies[i] == 0 {
                s.since[i] = None;
                if s.results[i].is_none() {
                    back.push(i);
                }
            }
        }
        back.sort_unstable();
        let counted = matches!(ended, Ended::Lost { .. });
        if counted {
            self.worker.tally.lost.fetch_add(1, Ordering::Relaxed);
        }
        for &i in &back {
            s.pending.push_back(i);
            if counted {
                s.losses[i] += 1;
                if s.losses[i] == 3 {
                    tracing::warn!(
                        "WARNING: job {i} has lost its worker 3 times; it is still re-dispatched"
                    );
                }
            }
        }
        if !back.is_empty() {
            self.batch.wake.notify_waiters();
        }
        let jobs = jobs_back(&back);
        let address = &self.worker.address;
        match ended {
            Ended::Finished => false,
            Ended::Idle => true,
            Ended::Gone => {
                tracing::warn!("worker {address} left the pool{jobs}");
                false
            }
            Ended::Lost { why, quarantine } => {
                if *quarantine {
                    s.quarantined.insert(self.worker.id);
                }
                let note = if *quarantine { "; quarantined" } else { "" };
                tracing::warn!("worker {address} {why}{note}{jobs}");
                !*quarantine
            }
        }
    }

    /// Takes the jobs to send now, each with a permit from `permits` (topped up from the
    /// worker's free capacity by just what is wanted): every idle slot's, and the lookahead's
    /// when enough of it is free (`group`); with nothing queued, stragglers for the idle slots.
    /// None are taken once the batch is done or stopped.
    fn take(&self, s: &mut State, held: &Held, group: usize, permits: &mut Permits) -> Taken {
        if s.remaining == 0 || self.stop.requested() {
            return Taken {
                jobs: Vec::new(),
                next: None,
                short: 0,
            };
        }
        let now = Instant::now();
        let (mut jobs, mut short) = self.take_queued(s, held.len(), group, permits);
        for &i in &jobs {
            s.copies[i] += 1;
            s.since[i].get_or_insert(now);
            s.holder[i] = Some(self.worker.id);
        }
        let room = self.straggler_room(self.slots.saturating_sub(held.len() + jobs.len()));
        let (mut ripe, next) = s.stragglers(held, room, now);
        let wanted = jobs.len() + ripe.len();
        permits.add(Permits::try_acquire(
            &self.worker.capacity,
            wanted.saturating_sub(permits.count()),
        ));
        let left = permits.count().saturating_sub(jobs.len());
        short += ripe.len().saturating_sub(left);
        ripe.truncate(left);
        for &i in &ripe {
            s.copies[i] += 1;
            let age = now - s.since[i].expect("a job in flight has a send time");
            tracing::info!(
                "job {i}, in flight on worker {} for {:.2} s, re-issued to worker {}",
                s.name(s.holder[i]),
                age.as_secs_f64(),
                self.worker.address
            );
        }
        jobs.extend(ripe);
        Taken { jobs, next, short }
    }

    /// The queued jobs [`Feeder::take`] sends now (at most as many as it has or gets
    /// permits for), and how many more it would send had it the permits.
    fn take_queued(
        &self,
        s: &mut State,
        held: usize,
        group: usize,
        permits: &mut Permits,
    ) -> (Vec<usize>, usize) {
        let idle = self.slots.saturating_sub(held);
        // Lookahead jobs come only from the jobs beyond what the pool's slots would take.
        let spare = s
            .pending
            .len()
            .saturating_sub(self.batch.slots.load(Ordering::Relaxed));
        let ahead = (self.slots + self.lookahead)
            .saturating_sub(held.max(self.slots))
            .min(spare);
        if idle == 0 && ahead < group {
            return (Vec::new(), 0);
        }
        let wanted = (idle + ahead).min(s.pending.len());
        permits.add(Permits::try_acquire(
            &self.worker.capacity,
            wanted.saturating_sub(permits.count()),
        ));
        let n = wanted.min(permits.count());
        (s.pending.drain(..n).collect(), wanted - n)
    }

    /// One session: sends jobs as there is room (`permits` to start with), books results as
    /// they come, until the batch has nothing left for this worker or the session is lost.
    /// `held` is left with the jobs sent and not answered, for the caller to requeue.
    async fn converse<S: Session>(
        &mut self,
        session: &mut S,
        held: &mut Held,
        mut permits: Permits,
    ) -> Ended {
        let batch = self.batch.clone();
        let capacity = self.worker.capacity.clone();
        // How many lookahead jobs are worth a send.
        let group = if session.packs_jobs() {
            (self.lookahead / 2).max(1)
        } else {
            1
        };
        let mut waiting: Option<Acquiring> = None;
        loop {
            // Registered before looking at the queue, so a requeue in between is not missed.
            let woken = batch.wake.notified();
            tokio::pin!(woken);
            woken.as_mut().enable();
            let Taken { jobs, next, short } = {
                let mut s = batch.state.lock().expect("batch lock");
                if s.quarantined.contains(&self.worker.id) {
                    return Ended::Finished;
                }
                self.take(&mut s, held, group, &mut permits)
            };
            if !jobs.is_empty() {
                let now = Instant::now();
                for &i in &jobs {
                    held.insert(i, now, permits.take(1));
                }
                let jobs: Vec<Job<'_>> = jobs
                    .iter()
                    .map(|&i| Job {
                        index: i,
                        genome: &batch.genomes[i].wire,
                        modules: batch.genomes[i].modules,
                        settings: &batch.settings,
                    })
                    .collect();
                if let Err(lost) = session.send(&jobs) {
                    return lost.into();
                }
            }
            // What was not used goes back at once.
            drop(permits.take(permits.count()));
            if short == 0 {
                waiting = None;
            } else if waiting.is_none() {
                waiting = Some(acquire(&capacity, self.turn(short)));
            }
            let Some(oldest) = held.oldest() else {
                if short == 0 {
                    // Nothing held and nothing to send: the session ends, and the feeder waits
                    // for work.
                    return Ended::Idle;
                }
                // Jobs wait for room on the worker.
                tokio::select! {
                    p = acquired(&mut waiting) => permits.add(p),
                    () = woken => {}
                    () = sleep_until(next) => {}
                    () = self.stop.stopped() => return Ended::Finished,
                    () = batch.done.stopped() => return Ended::Finished,
                    _ = self.gone.wait_for(|g| *g) => return Ended::Gone,
                }
                continue;
            };
            tokio::select! {
                answers = session.receive() => {
                    let answers = match answers {
                        Ok(answers) => answers,
                        Err(lost) => return lost.into(),
                    };
                    let now = Instant::now();
                    let tally = &self.worker.tally;
                    tally.answered.fetch_add(answers.len() as u64, Ordering::Relaxed);
                    let failed = answers.iter().filter(|(_, e)| e.fitness.is_none()).count();
                    tally.failed.fetch_add(failed as u64, Ordering::Relaxed);
                    let mut s = batch.state.lock().expect("batch lock");
                    // Times in flight are measured against the batch's median before this
                    // message's answers.
                    let unit = s.median_answer().map(|m| m.max(PACE_UNIT_FLOOR));
                    // A quarantined worker gets nothing more booked: its unbooked jobs stay
                    // held, and go back when the session ends at the loop's top. The lock is
                    // held over the answers, so only a disagreement among them (which
                    // quarantines this worker) can quarantine it after this look.
                    let mut answers = answers;
                    if s.quarantined.contains(&self.worker.id) {
                        answers.clear();
                    }
                    for (i, e) in answers {
                        let sent = held.remove(i);
                        if let (Some(sent), Some(unit)) = (sent, unit)
                            && self.worker.pace.record((now - sent).as_secs_f64() / unit.as_secs_f64())
                        {
                            tracing::info!(
                                "worker {} answers at about {:.1} times its batches' median time: \
                                 its late jobs are re-issued however many a batch waits on",
                                self.worker.address,
                                self.worker.pace.get()
                            );
                            // Idle feeders may now find its jobs late.
                            batch.wake.notify_waiters();
                        }
                        s.copies[i] = s.copies[i].saturating_sub(1);
                        if s.copies[i] == 0 {
                            s.since[i] = None;
                        }
                        match &s.results[i] {
                            None => {
                                s.results[i] = Some(e);
                                s.booked_by[i] = Some(self.worker.id);
                                s.remaining -= 1;
                                if let Some(sent) = sent {
                                    s.answered_after.push(now - sent);
                                    if s.answered_after.len() == REISSUE_MIN_ANSWERED {
                                        // Idle feeders may now look for stragglers.
                                        batch.wake.notify_waiters();
                                    }
                                }
                            }
                            // A copy that comes after the batch is complete is not compared.
                            Some(_) if s.remaining == 0 => {}
                            Some(first) if first.differences(&e).is_empty() => {}
                            Some(_) => {
                                disagree(&batch, &mut s, i, &self.worker);
                                break;
                            }
                        }
                    }
                    if s.remaining == 0 {
                        batch.done.request();
                        batch.wake.notify_waiters();
                    }
                    self.backoff = Duration::from_millis(100);
                }
                () = tokio::time::sleep_until((oldest + self.deadline).into()) => {
                    return Ended::Lost {
                        why: format!("missed the {}s deadline", self.deadline.as_secs()),
                        quarantine: false,
                    };
                }
                p = acquired(&mut waiting) => permits.add(p),
                _ = self.gone.wait_for(|g| *g) => return Ended::Gone,
                () = woken => {}
                () = sleep_until(next) => {}
                // What is still held are copies whose results are booked already.
                () = batch.done.stopped() => return Ended::Finished,
            }
        }
    }
}

/// Job `i`'s second result, from `worker`, differs from its first: neither is trusted. Both
/// workers are quarantined, the booked result is withdrawn with every other result either of
/// them gave the batch, and those jobs are evaluated again.
fn disagree<L>(batch: &Batch, s: &mut State, i: usize, worker: &Worker<L>) {
    let other = s.booked_by[i];
    let pair: Vec<u64> = std::iter::once(worker.id).chain(other).collect();
    s.quarantined.extend(&pair);
    let withdrawn = s.withdraw_results_of(&pair);
    tracing::error!(
        "job {i}: workers {} and {} returned different results; both are quarantined, and \
         the job and the {} other results they gave this batch are evaluated again",
        s.name(other),
        worker.address,
        withdrawn - 1
    );
    batch.wake.notify_waiters();
}

/// Sleeps until `at`, or forever without one.
async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at.into()).await,
        None => std::future::pending().await,
    }
}

/// "; jobs 3, 5 go back to the queue", or nothing when no job does.
fn jobs_back(back: &[usize]) -> String {
    match back {
        [] => String::new(),
        [i] => format!("; job {i} goes back to the queue"),
        _ => {
            let list: Vec<String> = back.iter().map(ToString::to_string).collect();
            format!("; jobs {} go back to the queue", list.join(", "))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::body::InitialBody;
    use modbots_common::rng::{Rng, Stream};
    use modbots_common::{ControllerKind, Genome};
    use std::collections::HashMap;

    /// When workers 1 and 2 disagree, every result either of them gave the batch is
    /// withdrawn; worker 3's stays, and so does that of worker 4, quarantined before for
    /// another reason. A job with no copy in flight goes back to the queue, one with a copy in
    /// flight waits for it, and each is counted as remaining again.
    #[test]
    fn a_disagreeing_pair_s_results_are_withdrawn_from_its_batch() {
        let mut s = State::new(7);
        let booked = [Some(1), Some(1), Some(2), Some(3), None, None, Some(4)];
        for (i, by) in booked.into_iter().enumerate() {
            if by.is_some() {
                s.results[i] = Some(crate::bench::null_evaluation(1));
                s.booked_by[i] = by;
            }
        }
        s.pending = VecDeque::from([4, 5]);
        s.remaining = 2;
        // Job 1 was re-issued and its copy is still out.
        s.copies[1] = 1;
        s.quarantined.extend([4, 1, 2]);
        assert_eq!(s.withdraw_results_of(&[1, 2]), 3);
        assert_eq!(s.remaining, 5);
        assert_eq!(s.pending, [4, 5, 0, 2]);
        let kept: Vec<usize> = (0..7).filter(|&i| s.results[i].is_some()).collect();
        assert_eq!(kept, [3, 6]);
        assert_eq!(
            s.booked_by,
            [None, None, None, Some(3), None, None, Some(4)]
        );
        // Nothing is withdrawn twice.
        assert_eq!(s.withdraw_results_of(&[1, 2]), 0);
        assert_eq!(s.remaining, 5);
    }

    #[test]
    fn the_running_median_is_the_sorted_list_s_middle_value() {
        let mut rng = Rng::new(7, Stream::Initial { individual: 0 });
        let mut median = RunningMedian::default();
        let mut all = Vec::new();
        assert_eq!(median.median(), None);
        for _ in 0..500 {
            // Many ties, and runs of rising and falling values.
            let d = Duration::from_millis(rng.below(40) as u64);
            median.push(d);
            all.push(d);
            let mut sorted = all.clone();
            sorted.sort();
            assert_eq!(median.median(), Some(sorted[sorted.len() / 2]));
            assert_eq!(median.len(), all.len());
        }
    }

    /// The answer of the test links: a result that names its genome (fitness = the root's
    /// sine amplitude), so a result booked at the wrong position is caught.
    fn answer(genome: &Genome) -> Evaluation {
        let Genome::Sine { body } = genome else {
            panic!("the tests use sine genomes");
        };
        Evaluation {
            fitness: Some(body.modules()[0].local.amplitude),
            ..crate::bench::null_evaluation(genome.module_count())
        }
    }

    /// A session whose results come from tasks, through a channel.
    struct Channelled {
        tx: tokio::sync::mpsc::UnboundedSender<(usize, Evaluation)>,
        rx: tokio::sync::mpsc::UnboundedReceiver<(usize, Evaluation)>,
        /// Whether to answer at all.
        answer: bool,
        /// Results left before the session closes (for a flaky worker).
        left: Option<usize>,
        gate: Option<Arc<tokio::sync::Semaphore>>,
        /// How long every answer takes, and whether it is a wrong one.
        delay: Duration,
        lie: bool,
        /// A job that takes this long on any worker.
        hold: Option<(usize, Duration)>,
    }

    impl Session for Channelled {
        fn send(&mut self, jobs: &[Job<'_>]) -> Result<(), Lost> {
            for job in jobs {
                let (tx, gate, mut result) = (
                    self.tx.clone(),
                    self.gate.clone(),
                    answer(&job.genome.genome().expect("a job's genome decodes")),
                );
                let index = job.index;
                if self.lie {
                    result.fitness = result.fitness.map(|f| f + 1.0);
                }
                let delay = match self.hold {
                    Some((held, long)) if held == index => long.max(self.delay),
                    _ => self.delay,
                };
                if self.answer {
                    tokio::spawn(async move {
                        if let Some(gate) = gate {
                            // Each permit of the gate lets one answer through.
                            gate.acquire().await.expect("the gate stays open").forget();
                        }
                        if !delay.is_zero() {
                            tokio::time::sleep(delay).await;
                        }
                        let _ = tx.send((index, result));
                    });
                }
            }
            Ok(())
        }

        async fn receive(&mut self) -> Result<Vec<(usize, Evaluation)>, Lost> {
            if self.left == Some(0) {
                return Err(Lost::Closed);
            }
            let first = self.rx.recv().await.expect("the session holds a sender");
            let mut ready = vec![first];
            while let Ok(more) = self.rx.try_recv() {
                ready.push(more);
            }
            if let Some(left) = &mut self.left {
                ready.truncate(*left);
                *left -= ready.len();
            }
            Ok(ready)
        }
    }

    /// How a test worker behaves.
    #[derive(Clone, Copy)]
    enum Behaviour {
        /// Answers every job.
        Good,
        /// Answers `n` jobs per session, then closes it.
        Flaky(usize),
        /// Takes jobs and never answers.
        Hang,
        /// Answers every job with a result for a job it was not sent.
        Garbage,
        /// Answers every job after this long.
        Slow(Duration),
        /// Answers every job after this long, with a wrong (well-formed) result.
        SlowLiar(Duration),
    }

    /// A test link: counts the jobs sent per batch (told by `controller_steps`) and behaves as
    /// told; a gate, if any, lets one answer through per permit.
    #[derive(Clone)]
    struct TestLink {
        behaviour: Behaviour,
        gate: Option<Arc<tokio::sync::Semaphore>>,
        sent: Arc<Mutex<HashMap<u32, usize>>>,
        /// A job that takes this long on this worker.
        hold: Option<(usize, Duration)>,
    }

    impl TestLink {
        fn new(behaviour: Behaviour) -> Self {
            TestLink {
                behaviour,
                gate: None,
                sent: Arc::default(),
                hold: None,
            }
        }
    }

    /// A [`TestLink`]'s session.
    struct TestSession {
        inner: Channelled,
        link: TestLink,
    }

    impl Session for TestSession {
        fn send(&mut self, jobs: &[Job<'_>]) -> Result<(), Lost> {
            for job in jobs {
                *self
                    .link
                    .sent
                    .lock()
                    .unwrap()
                    .entry(job.settings.controller_steps)
                    .or_default() += 1;
            }
            self.inner.send(jobs)
        }

        async fn receive(&mut self) -> Result<Vec<(usize, Evaluation)>, Lost> {
            let results = self.inner.receive().await?;
            if let Behaviour::Garbage = self.link.behaviour {
                return Err(Lost::Malformed("answered a job it does not hold".into()));
            }
            Ok(results)
        }
    }

    impl Link for TestLink {
        type Session = TestSession;

        async fn open(&mut self) -> Result<TestSession, Lost> {
            let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
            let inner = Channelled {
                tx,
                rx,
                answer: !matches!(self.behaviour, Behaviour::Hang),
                left: match self.behaviour {
                    Behaviour::Flaky(n) => Some(n),
                    _ => None,
                },
                gate: self.gate.clone(),
                delay: match self.behaviour {
                    Behaviour::Slow(d) | Behaviour::SlowLiar(d) => d,
                    _ => Duration::ZERO,
                },
                lie: matches!(self.behaviour, Behaviour::SlowLiar(_)),
                hold: self.hold,
            };
            Ok(TestSession {
                inner,
                link: self.clone(),
            })
        }
    }

    /// `pool.evaluate_batch` of `genomes`, encoded as the run loop encodes them.
    async fn evaluate<L: Link>(
        pool: &WorkerPool<L>,
        genomes: &[Genome],
        settings: EvalSettings,
        stop: &Stop,
        weight: u32,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let wires: Vec<WireGenome> = genomes.iter().map(WireGenome::of).collect();
        let candidates = Candidate::pairs(genomes, &wires);
        pool.evaluate_batch(&candidates, settings, stop, weight)
            .await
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

    /// Two experiments share one worker of 4 threads, which holds at most 8 jobs over both. While
    /// it is full, each answer frees one permit, and the one of weight 3 gets three jobs out
    /// for every one of the one of weight 1; both still get every result.
    #[test]
    fn batches_waiting_for_a_full_worker_take_turns_by_weight() {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        runtime.block_on(async {
            let gate = Arc::new(tokio::sync::Semaphore::new(0));
            let link = TestLink {
                gate: Some(gate.clone()),
                ..TestLink::new(Behaviour::Good)
            };
            let pool = Arc::new(
                WorkerPool::with_links(
                    vec![("gate".into(), link.clone(), 4)],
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
                    evaluate(&pool, &genomes(60), settings, &Stop::new(), weight).await
                })
            };
            let (heavy, light) = (batch(100, 3), batch(90, 1));
            let sent = |steps: u32| link.sent.lock().unwrap().get(&steps).copied().unwrap_or(0);
            let total = || sent(100) + sent(90);
            for _ in 0..500 {
                if total() >= 8 {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            // Nothing more goes out while the worker is full.
            tokio::time::sleep(Duration::from_millis(50)).await;
            assert_eq!(
                total(),
                8,
                "the worker's capacity is 8 jobs over both batches"
            );
            let (heavy_before, light_before) = (sent(100), sent(90));
            for _ in 0..40 {
                gate.add_permits(1);
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            for _ in 0..500 {
                if total() >= 48 {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            let (more_heavy, more_light) = (sent(100) - heavy_before, sent(90) - light_before);
            assert_eq!(more_heavy + more_light, 40, "one job out per answer");
            assert!(
                (28..=32).contains(&more_heavy),
                "weight 3 against 1: {more_heavy} jobs against {more_light}"
            );
            gate.add_permits(1_000);
            assert_eq!(heavy.await.unwrap().unwrap().len(), 60);
            assert_eq!(light.await.unwrap().unwrap().len(), 60);
        });
    }

    /// Runs one batch of 40 sine genomes on workers of the given behaviours (2 threads each)
    /// with a 1 s deadline, and checks every result is its own genome's.
    fn batch_on(workers: &[Behaviour]) {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        runtime.block_on(async {
            let links = workers
                .iter()
                .enumerate()
                .map(|(i, &b)| (format!("w{i}"), TestLink::new(b), 2))
                .collect();
            let pool = WorkerPool::with_links(links, Duration::from_secs(1)).unwrap();
            let genomes = genomes(40);
            let results = evaluate(&pool, &genomes, EvalSettings::default(), &Stop::new(), 1)
                .await
                .unwrap();
            let expected: Vec<Evaluation> = genomes.iter().map(answer).collect();
            assert_eq!(results, expected);
        });
    }

    /// Sessions that close after a few results, a worker that never answers (its jobs come
    /// back at the deadline) and one that answers garbage (quarantined): every job is still
    /// done once, with its own result.
    #[test]
    fn batched_jobs_survive_lost_sessions() {
        batch_on(&[Behaviour::Flaky(3), Behaviour::Good]);
        batch_on(&[Behaviour::Flaky(1), Behaviour::Flaky(2)]);
        batch_on(&[Behaviour::Hang, Behaviour::Good]);
        batch_on(&[Behaviour::Garbage, Behaviour::Flaky(5), Behaviour::Good]);
    }

    /// A closed pool whose only worker answers garbage fails the batch, naming what is not done.
    #[test]
    fn a_pool_of_quarantined_workers_fails_the_batch() {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let e = runtime
            .block_on(async {
                let pool = WorkerPool::with_links(
                    vec![("bad".into(), TestLink::new(Behaviour::Garbage), 2)],
                    Duration::from_secs(1),
                )
                .unwrap();
                evaluate(
                    &pool,
                    &genomes(10),
                    EvalSettings::default(),
                    &Stop::new(),
                    1,
                )
                .await
            })
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "every worker was quarantined with 10 of 10 jobs not done"
        );
    }

    /// A worker removed from the pool with jobs in flight gives them back at once, long before
    /// the deadline, and the rest of the pool does them.
    #[test]
    fn a_removed_worker_gives_its_jobs_back_at_once() {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        runtime.block_on(async {
            let hang = TestLink::new(Behaviour::Hang);
            let gate = Arc::new(tokio::sync::Semaphore::new(0));
            let good = TestLink {
                gate: Some(gate.clone()),
                ..TestLink::new(Behaviour::Good)
            };
            let pool = Arc::new(
                WorkerPool::with_links(
                    vec![("hang".into(), hang.clone(), 2), ("good".into(), good, 2)],
                    Duration::from_secs(3600),
                )
                .unwrap(),
            );
            let genomes = genomes(12);
            let batch = {
                let (pool, genomes) = (pool.clone(), genomes.clone());
                tokio::spawn(async move {
                    evaluate(&pool, &genomes, EvalSettings::default(), &Stop::new(), 1).await
                })
            };
            // Both workers hold 4 jobs (2 slots, 2 lookahead).
            for _ in 0..500 {
                if hang.sent.lock().unwrap().values().sum::<usize>() == 4 {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            assert_eq!(hang.sent.lock().unwrap().values().sum::<usize>(), 4);
            assert!(pool.remove_worker(0));
            gate.add_permits(1_000);
            let results = tokio::time::timeout(Duration::from_secs(30), batch)
                .await
                .expect("the batch ends without the removed worker")
                .unwrap()
                .unwrap();
            assert_eq!(results, genomes.iter().map(answer).collect::<Vec<_>>());
        });
    }

    /// A worker that takes jobs and never answers holds its generation up only until its jobs
    /// are stragglers, not until the (hour-long) deadline: they are dispatched again elsewhere.
    #[test]
    fn a_stalled_workers_jobs_are_dispatched_again_long_before_the_deadline() {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        runtime.block_on(async {
            let links = vec![
                ("hang".into(), TestLink::new(Behaviour::Hang), 2),
                ("good".into(), TestLink::new(Behaviour::Good), 2),
            ];
            let pool = WorkerPool::with_links(links, Duration::from_secs(3600)).unwrap();
            let genomes = genomes(40);
            let results = tokio::time::timeout(
                Duration::from_secs(60),
                evaluate(&pool, &genomes, EvalSettings::default(), &Stop::new(), 1),
            )
            .await
            .expect("the stalled worker's jobs are re-issued")
            .unwrap();
            assert_eq!(results, genomes.iter().map(answer).collect::<Vec<_>>());
        });
    }

    /// Two workers, one slow: its jobs are dispatched again to the fast one, and its own
    /// results come while job 9 (slow everywhere) keeps the batch going, so the two copies are
    /// compared. Equal, the batch ends with every result; different, neither is trusted: both
    /// workers are quarantined and, with no worker left, the batch fails instead of choosing.
    /// With a third worker, which evaluates again every job the two had results for, the
    /// batch ends with every result right.
    #[test]
    fn a_straggler_s_two_results_are_compared() {
        let run = |slow: Behaviour, spare: bool| {
            let runtime = tokio::runtime::Runtime::new().unwrap();
            runtime.block_on(async {
                let hold = Some((9, Duration::from_millis(1500)));
                // The fast worker takes 20 ms a job, so that the slow one has its first jobs
                // before the fast one has taken them all; it has a thread to spare for
                // re-issues while it runs job 9.
                let fast = Behaviour::Slow(Duration::from_millis(20));
                let mut links = vec![
                    (
                        "slow".into(),
                        TestLink {
                            hold,
                            ..TestLink::new(slow)
                        },
                        1,
                    ),
                    (
                        "fast".into(),
                        TestLink {
                            hold,
                            ..TestLink::new(fast)
                        },
                        2,
                    ),
                ];
                if spare {
                    links.push((
                        "spare".into(),
                        TestLink {
                            hold,
                            ..TestLink::new(fast)
                        },
                        1,
                    ));
                }
                let pool = WorkerPool::with_links(links, Duration::from_secs(3600)).unwrap();
                let genomes = genomes(10);
                let results = tokio::time::timeout(
                    Duration::from_secs(60),
                    evaluate(&pool, &genomes, EvalSettings::default(), &Stop::new(), 1),
                )
                .await
                .expect("the batch ends");
                results.map(|r| assert_eq!(r, genomes.iter().map(answer).collect::<Vec<_>>()))
            })
        };
        run(Behaviour::Slow(Duration::from_millis(400)), false)
            .expect("equal copies: every result");
        let e = run(Behaviour::SlowLiar(Duration::from_millis(400)), false)
            .expect_err("different copies: no result is chosen")
            .to_string();
        assert!(e.starts_with("every worker was quarantined"), "{e}");
        run(Behaviour::SlowLiar(Duration::from_millis(400)), true)
            .expect("a third worker gives every result, each right");
    }

    /// A worker ten times slower than the rest holds more of a batch than the few jobs that
    /// allow re-issue (its threads and lookahead). Once its answers have shown it slow, its late
    /// jobs are re-issued however many the batch waits on: in the second batch the other worker
    /// gets copies of them. Before [`Pace`], the second batch sent each job exactly once and
    /// waited for the slow worker.
    #[test]
    fn a_slow_worker_s_late_jobs_are_re_issued_however_many_are_left() {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        runtime.block_on(async {
            // The fast worker takes 150 ms a job, so that the slow one has its 16 jobs (8
            // threads, 8 lookahead) before the fast one has taken the rest.
            let slow = TestLink::new(Behaviour::Slow(Duration::from_millis(2000)));
            let fast = TestLink::new(Behaviour::Slow(Duration::from_millis(150)));
            let pool = WorkerPool::with_links(
                vec![
                    ("slow".into(), slow.clone(), 8),
                    ("fast".into(), fast.clone(), 8),
                ],
                Duration::from_secs(3600),
            )
            .unwrap();
            let genomes = genomes(48);
            for batch in 1..=2 {
                let settings = EvalSettings {
                    controller_steps: batch,
                    ..EvalSettings::default()
                };
                let results = tokio::time::timeout(
                    Duration::from_secs(60),
                    evaluate(&pool, &genomes, settings, &Stop::new(), 1),
                )
                .await
                .expect("the batch ends")
                .unwrap();
                assert_eq!(results, genomes.iter().map(answer).collect::<Vec<_>>());
            }
            let sent = |link: &TestLink, batch| link.sent.lock().unwrap().get(&batch).copied();
            let (to_slow, to_fast) = (sent(&slow, 2).unwrap(), sent(&fast, 2).unwrap());
            // More than a batch's few (an eighth of 48) were on the slow worker ...
            assert!(to_slow > 6, "the slow worker got only {to_slow} jobs");
            // ... and the fast one got copies of them.
            assert!(
                to_slow + to_fast > 48,
                "no job was re-issued: {to_slow} to the slow worker, {to_fast} to the fast one"
            );
        });
    }
}
