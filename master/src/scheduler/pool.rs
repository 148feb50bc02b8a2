//! A pool of workers behind links, with fault-tolerant scheduling.
//!
//! Every job is `Pending → InFlight { worker } → Done`. Each worker is fed by one task, its
//! [`Dispatcher`], over one session of its link at a time (batched dispatch: one gRPC call,
//! many jobs per message), with the jobs of every batch in progress: it keeps as many jobs in
//! flight as the worker has threads, plus a lookahead of queued ones (its capacity), and takes
//! them from the batches with jobs to send in turn, `weight` jobs a turn (see
//! [`WorkerPool::evaluate_batch`]). What a job costs the master is then the same however many
//! workers the pool has. A worker whose session disconnects, errs, misses the deadline or
//! sends a malformed result has produced no result for its jobs in flight: they go back to
//! `Pending` for any worker, so timing never decides a result. A worker that sends a malformed
//! result is quarantined in the batches it held jobs of; one that fails is retried with
//! exponential backoff. A `failed` result (the health guard) from a worker of this model
//! version is deterministic and is recorded at once. A job that loses its workers three times
//! is reported, and still only re-dispatched. While no worker is usable an open pool (a
//! service's) waits and says so.
//!
//! **Stragglers.** Once no job of a batch is queued and it waits on a few jobs
//! ([`REISSUE_FEW`], or an eighth of the batch), the batch's own task (the caller of
//! [`WorkerPool::evaluate_batch`]) offers a copy of each job that has been in flight elsewhere
//! for [`REISSUE_AFTER_MEDIANS`] times the batch's median (and at least [`REISSUE_MIN_AGE`]),
//! which a worker with an idle thread takes: a slow or stalled worker then holds its generation
//! up for little longer than a typical job. A job has at most two copies in flight, never two
//! on one worker. The first result is booked. When the second arrives while the batch is still
//! going it is compared with it bit for bit: equal, nothing changes; different, both workers
//! are quarantined in the batch, every result either gave it is withdrawn and evaluated again,
//! and it is logged as an error, so a result is never silently chosen between two that
//! disagree.
//!
//! Membership can change while a batch goes: [`WorkerPool::add_worker`] connects a worker that
//! registered with `modbots serve` (its dispatcher takes jobs of the batches in progress at
//! once), and [`WorkerPool::remove_worker`] drops one that stopped heartbeating: its jobs in
//! flight go back to the queue at once instead of waiting for the deadline.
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
use tokio::sync::{Notify, watch};

/// One connected worker, shared (behind an `Arc`) by the pool and its dispatcher.
struct Worker<L> {
    /// Unique within the pool, never reused.
    id: u64,
    address: String,
    link: L,
    threads: usize,
    /// Set when the worker is removed from the pool (or the pool is dropped): its dispatcher
    /// gives its jobs back and ends.
    gone: watch::Sender<bool>,
    /// What it has done, over every batch.
    tally: Arc<Tally>,
    /// How slowly it answers, over every batch.
    pace: Arc<Pace>,
    /// Tells its dispatcher that a batch it holds jobs of no longer wants them from it (the
    /// batch ended, or quarantined it), so that it gives them back and cancels them now.
    poke: Arc<Notify>,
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
    /// it. (Only the worker's dispatcher records, so updates do not race.)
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
    /// The process's runtime, on which the dispatchers run.
    runtime: Handle,
    members: Mutex<Members<L>>,
    /// Bumped whenever a worker joins or leaves, so batches in progress notice.
    changed: watch::Sender<u64>,
    /// The batches with jobs to send, which every dispatcher takes from.
    shared: Arc<Shared>,
    /// Whether workers may still join (a service's pool): then a batch with no usable worker
    /// waits for one instead of failing.
    open: bool,
    deadline: Duration,
}

/// What the pool's dispatchers share.
#[derive(Default)]
struct Shared {
    queue: Mutex<Queue>,
    /// Jobs queued over every batch in progress (kept by [`State`]).
    queued: Arc<AtomicUsize>,
    /// Threads over the pool's current workers: while no more jobs than this are queued, no
    /// worker takes lookahead jobs.
    threads: AtomicUsize,
    /// Woken when a batch gets jobs to send (it is listed, a job goes back to it, or it offers
    /// straggler copies), for the dispatchers with room for them.
    work: Notify,
}

/// The batches with jobs to send, in turn order. A batch is in it while its `listed` flag is
/// set; whoever finds it without jobs to send takes it out (under both locks, the queue's
/// first), and whoever gives it jobs while it is out puts it back (after its own lock is
/// released), so a batch with jobs to send is never left out.
#[derive(Default)]
struct Queue {
    batches: VecDeque<Arc<Batch>>,
    /// Jobs the front batch has had in its current turn.
    served: usize,
}

impl Queue {
    /// Takes the batch at `at` out (a new front starts its turn afresh).
    fn remove(&mut self, at: usize) {
        self.batches.remove(at);
        if at == 0 {
            self.served = 0;
        }
    }
}

impl Shared {
    /// Puts `batch`, whose `listed` flag was just set, at the back of the queue, and wakes the
    /// dispatchers waiting for work.
    fn list(&self, batch: &Arc<Batch>) {
        let mut q = lock_queue(&self.queue);
        // (It may have been closed since it claimed the listing.)
        if !batch.lock().closed {
            q.batches.push_back(batch.clone());
        }
        drop(q);
        self.work.notify_waiters();
    }

    /// After jobs were given to `batch` (and its lock released): puts it back in the queue if
    /// `relist` (see [`State::claim_listing`]), else wakes the dispatchers waiting for work.
    fn offer(&self, batch: &Arc<Batch>, relist: bool) {
        if relist {
            self.list(batch);
        } else {
            self.work.notify_waiters();
        }
    }

    /// Takes a finished batch out of the queue, so that it holds no genomes there.
    fn unlist(&self, batch: &Arc<Batch>) {
        let mut q = lock_queue(&self.queue);
        if q.batches.front().is_some_and(|b| Arc::ptr_eq(b, batch)) {
            q.served = 0;
        }
        q.batches.retain(|b| !Arc::ptr_eq(b, batch));
    }
}

fn lock_queue(queue: &Mutex<Queue>) -> std::sync::MutexGuard<'_, Queue> {
    queue.lock().expect("queue lock")
}

/// One batch's bookkeeping.
struct State {
    /// Its jobs queued (changed only through [`State::enqueue`] and [`State::dequeue`], which
    /// keep `queued`).
    pending: VecDeque<usize>,
    /// The pool's count of jobs queued over all batches ([`Shared::queued`]).
    queued: Arc<AtomicUsize>,
    /// Jobs whose straggler copy is offered (each once, oldest first), for a worker with an
    /// idle thread that does not hold the job already.
    reissue: VecDeque<usize>,
    results: Vec<Option<Evaluation>>,
    losses: Vec<u32>,
    remaining: usize,
    /// Ids of the workers quarantined in this batch.
    quarantined: HashSet<u64>,
    /// Per job: its copies in flight (at most 2, the second a straggler's re-issue).
    copies: Vec<u8>,
    /// Per job: the workers its copies in flight are on, and when each was sent.
    on: Vec<[Option<(u64, Instant)>; 2]>,
    /// Per job: whether it is in `reissue`.
    offered: Vec<bool>,
    /// Per job: the worker whose result is booked.
    booked_by: Vec<Option<u64>>,
    /// The address of every worker that took a job of the batch, by id (for messages).
    names: HashMap<u64, String>,
    /// The pace of every worker that took a job of the batch, by id.
    paces: HashMap<u64, Arc<Pace>>,
    /// How to tell each worker that took a job of the batch that it no longer wants them
    /// ([`Worker::poke`]), by id.
    pokes: HashMap<u64, Arc<Notify>>,
    /// How long each answered job was in flight, for the straggler threshold.
    answered_after: RunningMedian,
    /// Whether the batch is in the pool's queue ([`Queue`]).
    listed: bool,
    /// Set when the caller has the results (or gave up): nothing more is booked or sent.
    closed: bool,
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
    /// A batch of `n` jobs, all queued, counted in `queued`.
    fn new(n: usize, queued: Arc<AtomicUsize>) -> State {
        queued.fetch_add(n, Ordering::Relaxed);
        State {
            pending: (0..n).collect(),
            queued,
            reissue: VecDeque::new(),
            results: vec![None; n],
            losses: vec![0; n],
            remaining: n,
            quarantined: HashSet::new(),
            copies: vec![0; n],
            on: vec![[None; 2]; n],
            offered: vec![false; n],
            booked_by: vec![None; n],
            names: HashMap::new(),
            paces: HashMap::new(),
            pokes: HashMap::new(),
            answered_after: RunningMedian::default(),
            listed: false,
            closed: false,
        }
    }

    /// Queues job `i`.
    fn enqueue(&mut self, i: usize) {
        self.pending.push_back(i);
        self.queued.fetch_add(1, Ordering::Relaxed);
    }

    /// Queues `back` (jobs given back), in order.
    fn requeue(&mut self, back: &mut [usize]) {
        back.sort_unstable();
        for &i in back.iter() {
            self.enqueue(i);
        }
    }

    /// The next queued job.
    fn dequeue(&mut self) -> Option<usize> {
        let i = self.pending.pop_front();
        if i.is_some() {
            self.queued.fetch_sub(1, Ordering::Relaxed);
        }
        i
    }

    /// The caller has the results (or gave up): nothing more is booked, sent or queued.
    fn close(&mut self) {
        self.closed = true;
        self.queued.fetch_sub(self.pending.len(), Ordering::Relaxed);
        self.pending.clear();
        self.reissue.clear();
    }

    /// Whether the batch has jobs to send (queued, or straggler copies offered).
    fn has_work(&self) -> bool {
        !self.closed && self.remaining > 0 && !(self.pending.is_empty() && self.reissue.is_empty())
    }

    /// True when the batch has jobs to send but is out of the queue: the caller sets the flag
    /// here and lists the batch once its lock is released ([`Shared::offer`]).
    fn claim_listing(&mut self) -> bool {
        let claim = !self.listed && self.has_work();
        self.listed |= claim;
        claim
    }

    /// Job `i` goes out to worker `to` at `now`.
    fn send(&mut self, i: usize, to: u64, now: Instant) {
        self.copies[i] += 1;
        if let Some(free) = self.on[i].iter_mut().find(|w| w.is_none()) {
            *free = Some((to, now));
        }
    }

    /// When job `i`'s copy in flight longest was sent (None while none is).
    fn since(&self, i: usize) -> Option<Instant> {
        self.on[i].iter().flatten().map(|&(_, at)| at).min()
    }

    /// Whether worker `w` holds a copy of job `i`.
    fn holds(&self, i: usize, w: u64) -> bool {
        self.on[i].iter().flatten().any(|&(on, _)| on == w)
    }

    /// Worker `from` no longer holds job `i` (it answered, or the job was given back). True
    /// when it is then neither done nor in flight, so that it must go back to the queue.
    fn release(&mut self, i: usize, from: u64) -> bool {
        self.copies[i] = self.copies[i].saturating_sub(1);
        if let Some(w) = self.on[i]
            .iter_mut()
            .find(|w| w.is_some_and(|(on, _)| on == from))
        {
            *w = None;
        }
        if self.copies[i] > 0 {
            return false;
        }
        // (A closed batch's results are the caller's.)
        !self.closed && self.results[i].is_none()
    }

    /// The jobs in flight.
    fn in_flight(&self) -> usize {
        self.copies.iter().map(|&c| usize::from(c)).sum()
    }

    /// The worker of job `i`'s copy in flight longest.
    fn holder(&self, i: usize) -> Option<u64> {
        self.on[i]
            .iter()
            .flatten()
            .min_by_key(|&&(_, at)| at)
            .map(|&(w, _)| w)
    }

    /// Tells worker `w`, if it took jobs of the batch, to look at those it holds.
    fn poke(&self, w: Option<u64>) {
        if let Some(poke) = w.and_then(|w| self.pokes.get(&w)) {
            poke.notify_one();
        }
    }

    /// Tells every worker holding a job of the batch to look at those it holds.
    fn poke_holders(&self) {
        let mut holders: Vec<u64> = self
            .on
            .iter()
            .flatten()
            .flatten()
            .map(|&(w, _)| w)
            .collect();
        holders.sort_unstable();
        holders.dedup();
        for w in holders {
            self.poke(Some(w));
        }
    }

    /// Whether worker `me` may take a straggler copy of job `i`: it is in flight once, not on
    /// `me`, and not done.
    fn copy_for(&self, i: usize, me: u64) -> bool {
        self.results[i].is_none() && self.copies[i] == 1 && !self.holds(i, me)
    }

    /// How few jobs a batch waits on before any late one is re-issued.
    fn few(&self) -> usize {
        REISSUE_FEW.max(self.results.len() / 8)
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
                    self.enqueue(i);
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

    /// With nothing queued: the stragglers to offer copies of now (oldest first; none offered
    /// already), and when the next one will be old enough.
    fn stragglers(&self, now: Instant) -> (Vec<usize>, Option<Instant>) {
        // A generation waiting on a few jobs re-issues any that are late. When many are late
        // at once, the cause is rarely a slow worker (rather the master itself lagging behind
        // its results, or a lost node, which the deadline and the heartbeats handle), and
        // copies would only add load: `modbots bench-cluster` with an overloaded master ran
        // 32 % more jobs than individuals before this rule. Then only the late jobs of workers
        // known to be slow are re-issued: a slow worker can hold more of a batch than the few
        // (its threads and lookahead), and one run in five of a cluster with one slow worker
        // in 64 took 30-50 % longer waiting for it (docs/campaign.md).
        if !self.pending.is_empty() || self.closed {
            return (Vec::new(), None);
        }
        let only_slow = self.remaining > self.few();
        // Most of a batch's life no worker is slow: one look at the paces of the batch's
        // workers spares a lookup per job.
        if only_slow && !self.paces.values().any(|p| p.slow()) {
            return (Vec::new(), None);
        }
        let Some(age) = self.straggler_age() else {
            return (Vec::new(), None);
        };
        let mut ripe = Vec::new();
        let mut next: Option<Instant> = None;
        for i in 0..self.on.len() {
            let Some(since) = self.since(i) else { continue };
            if self.results[i].is_some()
                || self.copies[i] != 1
                || self.offered[i]
                || (only_slow && !self.slow(self.holder(i)))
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

/// A batch in progress, shared by its caller and the dispatchers holding its jobs.
struct Batch {
    genomes: Vec<BatchGenome>,
    settings: EvalSettings,
    state: Mutex<State>,
    /// Wakes the batch's own task, which looks for stragglers, for a pool left without a
    /// usable worker, and for the end: when its last queued job is taken, its median becomes
    /// trusted, it is down to its few last jobs, a worker is quarantined in it or found slow,
    /// and after every answer once it is stopped.
    wake: Notify,
    /// The caller's: once requested, no more of its jobs are sent.
    stop: Stop,
    /// Jobs a turn while batches take turns for workers.
    weight: usize,
}

impl Batch {
    /// Whether worker `me` may take jobs of the batch (given its state `s`).
    fn open_to(&self, s: &State, me: u64) -> bool {
        s.has_work() && !self.stop.requested() && !s.quarantined.contains(&me)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().expect("batch lock")
    }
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
            shared: Arc::default(),
            open,
            deadline,
        }
    }

    /// Adds a worker and starts its dispatcher.
    fn insert(&self, address: String, link: L, threads: usize) -> u64 {
        let threads = threads.max(1);
        let worker = {
            let mut m = self.members.lock().expect("members lock");
            let id = m.next_id;
            m.next_id += 1;
            let worker = Arc::new(Worker {
                id,
                address,
                link,
                threads,
                gone: watch::channel(false).0,
                tally: Arc::default(),
                pace: Arc::default(),
                poke: Arc::default(),
                joined: Instant::now(),
            });
            m.workers.push(worker.clone());
            self.shared.threads.fetch_add(threads, Ordering::Relaxed);
            worker
        };
        let id = worker.id;
        let dispatcher = Dispatcher {
            gone: worker.gone.subscribe(),
            worker,
            shared: self.shared.clone(),
            deadline: self.deadline,
            backoff: BACKOFF_FIRST,
        };
        self.runtime.spawn(dispatcher.run());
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
                self.shared.threads.fetch_sub(w.threads, Ordering::Relaxed);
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
    /// (its capacity); while the batches have more jobs than the workers have room for, they
    /// take turns for each worker's free room, `weight` jobs a turn, so experiments share in
    /// proportion to their weights, whatever their population sizes: a large experiment cannot
    /// starve a small one, and jobs wait in the master for the first free thread rather than
    /// in one worker's queue. A call alone on the pool uses every worker's whole capacity.
    /// The weight never changes a result.
    ///
    /// The call's own task looks after the batch meanwhile: it offers straggler copies when
    /// they are due, and notices a pool left without a usable worker.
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
            state: Mutex::new(State::new(n, self.shared.queued.clone())),
            wake: Notify::new(),
            stop: stop.clone(),
            weight,
        });
        let mut changes = self.changed.subscribe();
        let mut members: Vec<u64> = Vec::new();
        let mut members_changed = true;
        let mut said_waiting = false;
        let ended = loop {
            if members_changed {
                changes.borrow_and_update();
                members_changed = false;
                let m = self.members.lock().expect("members lock");
                members = m.workers.iter().map(|w| w.id).collect();
            }
            let (next, relist, offered, unusable) = {
                let mut s = batch.lock();
                if s.remaining == 0 {
                    break Ended::Finished;
                }
                if stop.requested() {
                    if s.in_flight() == 0 {
                        break Ended::Stopped;
                    }
                    (None, false, false, false)
                } else {
                    let (ripe, next) = s.stragglers(Instant::now());
                    for &i in &ripe {
                        s.offered[i] = true;
                        s.reissue.push_back(i);
                    }
                    let unusable = members.iter().all(|w| s.quarantined.contains(w));
                    (next, s.claim_listing(), !ripe.is_empty(), unusable)
                }
            };
            if relist || offered {
                self.shared.offer(&batch, relist);
            }
            if unusable {
                let remaining = batch.lock().remaining;
                if !self.open {
                    break Ended::Unusable(remaining);
                }
                if !said_waiting {
                    tracing::warn!(
                        "no usable worker; waiting for one to join ({remaining} jobs pending)"
                    );
                    said_waiting = true;
                }
            }
            tokio::select! {
                () = batch.wake.notified() => {}
                () = sleep_until(next) => {}
                _ = changes.changed() => members_changed = true,
                () = stop.stopped(), if !stop.requested() => {}
            }
        };
        let results = {
            let mut s = batch.lock();
            s.close();
            // Copies still out (of stragglers, or on workers quarantined here) are of no use.
            s.poke_holders();
            std::mem::take(&mut s.results)
        };
        self.shared.unlist(&batch);
        match ended {
            Ended::Finished => Ok(results
                .into_iter()
                .map(|r| r.expect("every job done"))
                .collect()),
            Ended::Stopped => Err(Stopped.into()),
            Ended::Unusable(remaining) => {
                bail!("every worker was quarantined with {remaining} of {n} jobs not done")
            }
        }
    }
}

/// How a batch's call ended.
enum Ended {
    /// Every job has its result.
    Finished,
    /// The caller asked to stop, and no job is in flight any more.
    Stopped,
    /// Every worker of a closed pool was quarantined with this many jobs not done.
    Unusable(usize),
}

impl<L: Link> Drop for WorkerPool<L> {
    /// Ends the dispatchers: a pool that is gone has no batch for them.
    fn drop(&mut self) {
        for w in &self.members.get_mut().expect("members lock").workers {
            w.gone.send_replace(true);
        }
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
/// The first wait before a worker whose session was lost is tried again; it doubles with
/// every loss in a row, up to [`BACKOFF_MOST`].
const BACKOFF_FIRST: Duration = Duration::from_millis(100);
const BACKOFF_MOST: Duration = Duration::from_secs(30);

/// What ended a session.
enum Over {
    /// It holds nothing and has nothing to send: the dispatcher waits for work.
    Idle,
    /// The worker was removed from the pool (or the pool dropped): the dispatcher ends.
    Gone,
    /// The session produced no result for its jobs in flight; why, and whether the worker is
    /// quarantined for it (in every batch it held jobs of).
    Lost { why: String, quarantine: bool },
}

impl From<Lost> for Over {
    /// How a loss is logged, and whether it quarantines the worker.
    fn from(lost: Lost) -> Over {
        let (why, quarantine) = match lost {
            Lost::Malformed(why) => (why, true),
            Lost::Closed => ("closed the stream without a result".into(), false),
            Lost::Failed(why) => (format!("failed: {why}"), false),
        };
        Over::Lost { why, quarantine }
    }
}

/// A job a session holds.
struct HeldJob {
    batch: Arc<Batch>,
    /// Its position in the batch.
    index: usize,
    sent: Instant,
}

/// The jobs a session holds, by their ids on it, and the order they were sent in, so that
/// the oldest (whose deadline comes first) is found without scanning them all on every result.
#[derive(Default)]
struct Held {
    jobs: HashMap<u64, HeldJob>,
    /// Ids in the order sent; answered jobs are dropped from the front lazily.
    sent: VecDeque<(u64, Instant)>,
    /// The next job's id.
    next: u64,
}

impl Held {
    fn len(&self) -> usize {
        self.jobs.len()
    }

    /// Holds job `index` of `batch`, sent `at`; returns its id on the session.
    fn insert(&mut self, batch: Arc<Batch>, index: usize, at: Instant) -> u64 {
        let id = self.next;
        self.next += 1;
        self.jobs.insert(
            id,
            HeldJob {
                batch,
                index,
                sent: at,
            },
        );
        self.sent.push_back((id, at));
        id
    }

    /// When the oldest job still held was sent.
    fn oldest(&mut self) -> Option<Instant> {
        while let Some(&(id, at)) = self.sent.front() {
            if self.jobs.contains_key(&id) {
                return Some(at);
            }
            self.sent.pop_front();
        }
        None
    }

    /// Takes out every job of `batch`: their ids and positions.
    fn take_batch(&mut self, batch: &Arc<Batch>) -> Vec<(u64, usize)> {
        let ids: Vec<(u64, usize)> = self
            .jobs
            .iter()
            .filter(|(_, j)| Arc::ptr_eq(&j.batch, batch))
            .map(|(&id, j)| (id, j.index))
            .collect();
        for (id, _) in &ids {
            self.jobs.remove(id);
        }
        ids
    }

    /// Every job held, grouped by batch.
    fn by_batch(self) -> Vec<(Arc<Batch>, Vec<usize>)> {
        let mut groups: Vec<(Arc<Batch>, Vec<usize>)> = Vec::new();
        for (_, job) in self.jobs {
            match groups.iter_mut().find(|(b, _)| Arc::ptr_eq(b, &job.batch)) {
                Some((_, jobs)) => jobs.push(job.index),
                None => groups.push((job.batch, vec![job.index])),
            }
        }
        groups
    }
}

/// Feeds one worker the jobs of every batch in progress, over one session at a time, for as
/// long as the worker is in the pool.
///
/// Keeps a job on every thread, plus a lookahead of up to as many (at most [`MAX_LOOKAHEAD`]),
/// taken only while more jobs are queued over all batches than the pool has threads: the last
/// jobs of a generation go to idle threads rather than queue behind busy ones, and with many
/// experiments a thread that finishes an episode has the next one there. An idle thread is filled
/// at once; over a link that packs jobs into messages, the lookahead is topped up once half of
/// it is free, so jobs go out several to a message while the worker always has some queued.
/// A session is opened only when there is a job for it, and closed when it holds nothing.
///
/// When a session is lost, its unanswered jobs go back to their batches' queues, and the
/// worker is tried again after a backoff (doubling from [`BACKOFF_FIRST`] to [`BACKOFF_MOST`]).
struct Dispatcher<L: Link> {
    worker: Arc<Worker<L>>,
    shared: Arc<Shared>,
    deadline: Duration,
    gone: watch::Receiver<bool>,
    backoff: Duration,
}

impl<L: Link> Dispatcher<L> {
    async fn run(mut self) {
        loop {
            if !self.wait_for_work().await {
                return;
            }
            // Its own handle on the worker's link (clones share the connection).
            let mut link = self.worker.link.clone();
            let opened = tokio::select! {
                opened = link.open() => opened,
                _ = self.gone.wait_for(|g| *g) => return,
            };
            let mut held = Held::default();
            // Dropping the session at the end of the arm abandons what the worker still holds.
            let over = match opened {
                Ok(mut session) => self.converse(&mut session, &mut held).await,
                Err(lost) => lost.into(),
            };
            self.give_back(held, &over);
            match over {
                Over::Idle => continue,
                Over::Gone => return,
                Over::Lost { .. } => {}
            }
            // Back off before trying this worker again (tonic re-dials a lost connection
            // lazily).
            tokio::select! {
                () = tokio::time::sleep(self.backoff) => {}
                _ = self.gone.wait_for(|g| *g) => return,
            }
            self.backoff = (self.backoff * 2).min(BACKOFF_MOST);
        }
    }

    /// Waits until a batch has a job this worker may take (a session is opened only then).
    /// False when the worker is gone instead.
    async fn wait_for_work(&mut self) -> bool {
        loop {
            // Registered before looking, so that work offered in between is not missed.
            let offered = self.shared.work.notified();
            tokio::pin!(offered);
            offered.as_mut().enable();
            if *self.gone.borrow() {
                return false;
            }
            if self.work_waits() {
                return true;
            }
            tokio::select! {
                () = offered => {}
                _ = self.gone.wait_for(|g| *g) => return false,
            }
        }
    }

    /// Whether a batch has a job this worker may take now.
    fn work_waits(&self) -> bool {
        let me = self.worker.id;
        let copies = !self.worker.pace.slow();
        lock_queue(&self.shared.queue).batches.iter().any(|b| {
            let s = b.lock();
            b.open_to(&s, me)
                && (!s.pending.is_empty()
                    || (copies && s.reissue.iter().any(|&i| s.copy_for(i, me))))
        })
    }

    /// One session: sends jobs as there is room, books results as they come, until the
    /// session holds nothing and has nothing to send, or is lost. `held` is left with the jobs
    /// sent and not answered, for the caller to give back.
    async fn converse<S: Session>(&mut self, session: &mut S, held: &mut Held) -> Over {
        let threads = self.worker.threads;
        let capacity = capacity_of(threads);
        // How many lookahead jobs are worth a send.
        let group = if session.packs_jobs() {
            ((capacity - threads) / 2).max(1)
        } else {
            1
        };
        let shared = self.shared.clone();
        let poke = self.worker.poke.clone();
        loop {
            // Registered before looking at the queue, so that work offered in between is not
            // missed.
            let offered = shared.work.notified();
            tokio::pin!(offered);
            offered.as_mut().enable();
            let taken = self.take(held.len(), group);
            if !taken.is_empty() {
                let now = Instant::now();
                let jobs: Vec<Job<'_>> = taken
                    .iter()
                    .map(|(batch, i)| Job {
                        id: held.insert(batch.clone(), *i, now),
                        index: *i,
                        genome: &batch.genomes[*i].wire,
                        modules: batch.genomes[*i].modules,
                        settings: &batch.settings,
                    })
                    .collect();
                if let Err(lost) = session.send(&jobs) {
                    return lost.into();
                }
            }
            let Some(oldest) = held.oldest() else {
                // Nothing held and nothing to send: the session ends, and the dispatcher waits
                // for work.
                return Over::Idle;
            };
            let room = held.len() < threads || capacity.saturating_sub(held.len()) >= group;
            // Answers, or None when poked.
            let answers = tokio::select! {
                answers = session.receive() => Some(answers),
                () = tokio::time::sleep_until((oldest + self.deadline).into()) => {
                    return Over::Lost {
                        why: format!("missed the {}s deadline", self.deadline.as_secs()),
                        quarantine: false,
                    };
                }
                () = &mut offered, if room => continue,
                () = poke.notified() => None,
                _ = self.gone.wait_for(|g| *g) => return Over::Gone,
            };
            match answers {
                Some(Ok(answers)) => self.book(session, held, answers),
                Some(Err(lost)) => return lost.into(),
                None => self.drop_unwanted(session, held),
            }
        }
    }

    /// Takes the jobs to send now, from the batches in the queue in turn: one for every idle
    /// thread, and the lookahead's when enough of it is free (`group`) and more jobs are queued
    /// than the pool has threads; straggler copies for idle threads only, and none while the
    /// worker is slow itself, since they would be late again.
    fn take(&self, held: usize, group: usize) -> Vec<(Arc<Batch>, usize)> {
        let threads = self.worker.threads;
        let mut idle = threads.saturating_sub(held);
        // Lookahead jobs come only from the jobs beyond what the pool's threads would take.
        let spare = self
            .shared
            .queued
            .load(Ordering::Relaxed)
            .saturating_sub(self.shared.threads.load(Ordering::Relaxed));
        let mut ahead = capacity_of(threads)
            .saturating_sub(held.max(threads))
            .min(spare);
        if idle == 0 && ahead < group {
            return Vec::new();
        }
        let me = self.worker.id;
        let copies = !self.worker.pace.slow();
        let now = Instant::now();
        let mut taken = Vec::new();
        let mut q = lock_queue(&self.shared.queue);
        let mut at = 0;
        while idle + ahead > 0 && at < q.batches.len() {
            let batch = q.batches[at].clone();
            let mut s = batch.lock();
            if !s.has_work() || batch.stop.requested() {
                s.listed = false;
                drop(s);
                q.remove(at);
                continue;
            }
            if s.quarantined.contains(&me) {
                // Others may take its jobs.
                at += 1;
                continue;
            }
            // A batch alone in the queue takes what there is room for; else its turn's rest.
            let turn = if q.batches.len() == 1 {
                usize::MAX
            } else if at == 0 {
                batch.weight.saturating_sub(q.served).max(1)
            } else {
                batch.weight
            };
            let before = taken.len();
            let n = s.pending.len().min(turn).min(idle + ahead);
            for _ in 0..n {
                let i = s.dequeue().expect("n jobs are queued");
                s.send(i, me, now);
                taken.push((batch.clone(), i));
            }
            let into_idle = n.min(idle);
            idle -= into_idle;
            ahead -= n - into_idle;
            if n > 0 && s.pending.is_empty() {
                // Its task may now look for stragglers.
                batch.wake.notify_one();
            }
            if copies && idle > 0 && n < turn && !s.reissue.is_empty() {
                let mut left = turn - n;
                let mut kept = VecDeque::new();
                while let Some(i) = s.reissue.pop_front() {
                    if s.results[i].is_some() || s.copies[i] != 1 {
                        // Done, or back in the queue, since it was offered.
                        s.offered[i] = false;
                    } else if idle == 0 || left == 0 || !s.copy_for(i, me) {
                        kept.push_back(i);
                    } else {
                        s.offered[i] = false;
                        let age = now - s.since(i).expect("a job in flight has a send time");
                        tracing::info!(
                            "job {i}, in flight on worker {} for {:.2} s, re-issued to worker {}",
                            s.name(s.holder(i)),
                            age.as_secs_f64(),
                            self.worker.address
                        );
                        s.send(i, me, now);
                        taken.push((batch.clone(), i));
                        idle -= 1;
                        left -= 1;
                    }
                }
                s.reissue = kept;
            }
            let took = taken.len() - before;
            if took > 0 && !s.names.contains_key(&me) {
                s.names.insert(me, self.worker.address.clone());
                s.paces.insert(me, self.worker.pace.clone());
                s.pokes.insert(me, self.worker.poke.clone());
            }
            let more = s.has_work();
            if !more {
                s.listed = false;
            }
            drop(s);
            if !more {
                q.remove(at);
            } else if took > 0 && at == 0 && q.batches.len() > 1 {
                q.served += took;
                if q.served >= batch.weight {
                    // Its turn is over: to the back.
                    q.batches.rotate_left(1);
                    q.served = 0;
                } else {
                    at += 1;
                }
            } else {
                at += 1;
            }
        }
        taken
    }

    /// Books the results of a reply into their batches.
    fn book<S: Session>(
        &mut self,
        session: &mut S,
        held: &mut Held,
        answers: Vec<(u64, Evaluation)>,
    ) {
        let now = Instant::now();
        let me = self.worker.id;
        let tally = &self.worker.tally;
        tally
            .answered
            .fetch_add(answers.len() as u64, Ordering::Relaxed);
        let failed = answers.iter().filter(|(_, e)| e.fitness.is_none()).count();
        tally.failed.fetch_add(failed as u64, Ordering::Relaxed);
        self.backoff = BACKOFF_FIRST;
        for (id, e) in answers {
            // A session gives results of the jobs it holds only.
            let Some(HeldJob { batch, index, sent }) = held.jobs.remove(&id) else {
                continue;
            };
            let i = index;
            let mut s = batch.lock();
            let free = s.release(i, me);
            if s.closed {
                continue;
            }
            let mut wake = batch.stop.requested();
            let mut back = Vec::new();
            let mut withdrawn = false;
            // Quarantined here, it gets nothing more booked in the batch, and gives back the
            // rest of its jobs of it.
            let mut abandon = s.quarantined.contains(&me);
            if abandon {
                if free {
                    back.push(i);
                }
            } else {
                // Times in flight are measured against the batch's median before this answer.
                let unit = s.median_answer().map(|m| m.max(PACE_UNIT_FLOOR));
                if let Some(unit) = unit
                    && self
                        .worker
                        .pace
                        .record((now - sent).as_secs_f64() / unit.as_secs_f64())
                {
                    tracing::info!(
                        "worker {} answers at about {:.1} times its batches' median time: \
                         its late jobs are re-issued however many a batch waits on",
                        self.worker.address,
                        self.worker.pace.get()
                    );
                    wake = true;
                }
                match &s.results[i] {
                    None => {
                        s.results[i] = Some(e);
                        s.booked_by[i] = Some(me);
                        s.remaining -= 1;
                        s.answered_after.push(now - sent);
                        // Its median is now trusted, or it is down to its last few jobs: its
                        // task looks for stragglers.
                        wake |= s.answered_after.len() == REISSUE_MIN_ANSWERED
                            || s.remaining <= s.few();
                    }
                    // A copy that comes after the batch is complete is not compared.
                    Some(_) if s.remaining == 0 => {}
                    Some(first) if first.differences(&e).is_empty() => {}
                    Some(_) => {
                        disagree(&mut s, i, me, &self.worker.address);
                        withdrawn = true;
                        abandon = true;
                        wake = true;
                    }
                }
                // Its copies of a batch complete are of no use.
                abandon |= s.remaining == 0;
            }
            if abandon {
                // Its task looks again, as after any give-back.
                wake = true;
                back.extend(self.abandon(&mut s, &batch, session, held));
            }
            let added = withdrawn || !back.is_empty();
            s.requeue(&mut back);
            let relist = s.claim_listing();
            drop(s);
            if wake {
                batch.wake.notify_one();
            }
            if added {
                self.shared.offer(&batch, relist);
            }
        }
    }

    /// Takes every job of `batch` (state `s`) out of `held` and cancels it on the worker;
    /// returns those that must go back to the queue (neither done nor in flight elsewhere),
    /// for the caller to queue.
    fn abandon<S: Session>(
        &self,
        s: &mut State,
        batch: &Arc<Batch>,
        session: &mut S,
        held: &mut Held,
    ) -> Vec<usize> {
        let jobs = held.take_batch(batch);
        let ids: Vec<u64> = jobs.iter().map(|&(id, _)| id).collect();
        session.cancel(&ids);
        jobs.into_iter()
            .map(|(_, i)| i)
            .filter(|&i| s.release(i, self.worker.id))
            .collect()
    }

    /// Gives back and cancels the jobs held of batches that no longer want them from this
    /// worker: ended, or having quarantined it (they go back to the queue for the others).
    fn drop_unwanted<S: Session>(&self, session: &mut S, held: &mut Held) {
        let me = self.worker.id;
        let mut batches: Vec<Arc<Batch>> = Vec::new();
        for job in held.jobs.values() {
            if !batches.iter().any(|b| Arc::ptr_eq(b, &job.batch)) {
                batches.push(job.batch.clone());
            }
        }
        for batch in batches {
            let mut s = batch.lock();
            if !(s.closed || s.remaining == 0 || s.quarantined.contains(&me)) {
                continue;
            }
            let mut back = self.abandon(&mut s, &batch, session, held);
            s.requeue(&mut back);
            let relist = s.claim_listing();
            drop(s);
            // Its task looks again: a stopped batch may have nothing in flight now, and a
            // job whose copy was given back may be late again.
            batch.wake.notify_one();
            if !back.is_empty() {
                self.shared.offer(&batch, relist);
            }
        }
    }

    /// Puts the jobs a session left unanswered back in their batches' queues and logs why.
    fn give_back(&self, held: Held, over: &Over) {
        let me = self.worker.id;
        let counted = matches!(over, Over::Lost { .. });
        let quarantine = matches!(
            over,
            Over::Lost {
                quarantine: true,
                ..
            }
        );
        if counted {
            self.worker.tally.lost.fetch_add(1, Ordering::Relaxed);
        }
        let mut returned = Vec::new();
        for (batch, jobs) in held.by_batch() {
            let mut s = batch.lock();
            // A job goes back unless it is done or its other copy is still in flight.
            let mut back: Vec<usize> = jobs.into_iter().filter(|&i| s.release(i, me)).collect();
            s.requeue(&mut back);
            for &i in &back {
                if counted {
                    s.losses[i] += 1;
                    if s.losses[i] == 3 {
                        tracing::warn!(
                            "WARNING: job {i} has lost its worker 3 times; it is still \
                             re-dispatched"
                        );
                    }
                }
            }
            if quarantine {
                s.quarantined.insert(me);
            }
            let relist = s.claim_listing();
            drop(s);
            // Its task looks again (for a pool left without a usable worker, for the end of
            // a stopped batch, and for stragglers: a job whose re-issued copy came back
            // unanswered may be late again).
            batch.wake.notify_one();
            if !back.is_empty() {
                self.shared.offer(&batch, relist);
                returned.push(back);
            }
        }
        let jobs = jobs_back(&returned);
        let address = &self.worker.address;
        match over {
            Over::Idle => {}
            Over::Gone => tracing::warn!("worker {address} left the pool{jobs}"),
            Over::Lost { why, quarantine } => {
                let note = if *quarantine { "; quarantined" } else { "" };
                tracing::warn!("worker {address} {why}{note}{jobs}");
            }
        }
    }
}

/// Job `i`'s second result, from worker `me` (at `address`), differs from its first: neither is
/// trusted. Both workers are quarantined in the batch, the booked result is withdrawn with
/// every other result either of them gave the batch, and those jobs are evaluated again.
fn disagree(s: &mut State, i: usize, me: u64, address: &str) {
    let other = s.booked_by[i];
    let pair: Vec<u64> = std::iter::once(me).chain(other).collect();
    s.quarantined.extend(&pair);
    // The other gives back its jobs of the batch now, not as they come back.
    s.poke(other);
    let withdrawn = s.withdraw_results_of(&pair);
    tracing::error!(
        "job {i}: workers {} and {address} returned different results; both are quarantined, \
         and the job and the {} other results they gave this batch are evaluated again",
        s.name(other),
        withdrawn - 1
    );
}

/// Sleeps until `at`, or forever without one.
async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at.into()).await,
        None => std::future::pending().await,
    }
}

/// "; jobs 3, 5 go back to the queue", or nothing when no job does; the jobs of each batch
/// are listed apart.
fn jobs_back(back: &[Vec<usize>]) -> String {
    let list = |jobs: &[usize]| {
        jobs.iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    };
    match back {
        [] => String::new(),
        [one] if one.len() == 1 => format!("; job {} goes back to the queue", one[0]),
        [one] => format!("; jobs {} go back to the queue", list(one)),
        many => {
            let each: Vec<String> = many.iter().map(|jobs| list(jobs)).collect();
            format!(
                "; jobs {} of {} batches go back to their queues",
                each.join(" / "),
                many.len()
            )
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
        let mut s = State::new(7, Arc::default());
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
        tx: tokio::sync::mpsc::UnboundedSender<(u64, Evaluation)>,
        rx: tokio::sync::mpsc::UnboundedReceiver<(u64, Evaluation)>,
        /// Jobs cancelled: their results are dropped.
        cancelled: HashSet<u64>,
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
                let (id, index) = (job.id, job.index);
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
                        let _ = tx.send((id, result));
                    });
                }
            }
            Ok(())
        }

        fn cancel(&mut self, ids: &[u64]) {
            self.cancelled.extend(ids);
        }

        async fn receive(&mut self) -> Result<Vec<(u64, Evaluation)>, Lost> {
            if self.left == Some(0) {
                return Err(Lost::Closed);
            }
            let mut ready = Vec::new();
            while ready.is_empty() {
                let first = self.rx.recv().await.expect("the session holds a sender");
                ready.push(first);
                while let Ok(more) = self.rx.try_recv() {
                    ready.push(more);
                }
                ready.retain(|(id, _)| !self.cancelled.contains(id));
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
        /// Jobs cancelled on its sessions.
        cancelled: Arc<AtomicUsize>,
        /// A job that takes this long on this worker.
        hold: Option<(usize, Duration)>,
    }

    impl TestLink {
        fn new(behaviour: Behaviour) -> Self {
            TestLink {
                behaviour,
                gate: None,
                sent: Arc::default(),
                cancelled: Arc::default(),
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

        fn cancel(&mut self, ids: &[u64]) {
            self.link.cancelled.fetch_add(ids.len(), Ordering::Relaxed);
            self.inner.cancel(ids);
        }

        async fn receive(&mut self) -> Result<Vec<(u64, Evaluation)>, Lost> {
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
                cancelled: HashSet::new(),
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
    /// it is full, each answer frees one place, and the one of weight 3 gets three jobs out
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
    /// Once the batch is complete, the stalled worker's copies are cancelled at once.
    #[test]
    fn a_stalled_workers_jobs_are_dispatched_again_long_before_the_deadline() {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        runtime.block_on(async {
            let hang = TestLink::new(Behaviour::Hang);
            let links = vec![
                ("hang".into(), hang.clone(), 2),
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
            let held = hang.sent.lock().unwrap().values().sum::<usize>();
            assert!(held > 0, "the stalled worker took jobs");
            for _ in 0..500 {
                if hang.cancelled.load(Ordering::Relaxed) == held {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            assert_eq!(
                hang.cancelled.load(Ordering::Relaxed),
                held,
                "every job the stalled worker holds is cancelled"
            );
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
