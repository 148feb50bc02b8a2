//! `modbots bench-cluster`: a campaign on a simulated cluster, to see whether one master keeps
//! a large allocation busy.
//!
//! The master is the real one: this binary's `modbots serve` in a child process, with its
//! scheduler, its run stores and its experiment table in a scratch directory. The experiments
//! are submitted to it over gRPC as a client would, and the workers join it as
//! `modbots-worker serve --master` does. Only the workers are simulated: each serves the
//! `Evaluator` service's `EvaluateStream` and `Info` calls on loopback ([`SimService`]) and has
//! a number of slots (threads); a job waits for a free slot in arrival order, as on a real
//! worker, and then *sleeps* instead of simulating, so the workers cost this machine little CPU
//! and the master's cost per job is what is measured. A slot is free again from the instant
//! its job's sleep ends, however late the worker's timer fires ([`run_slots`]).
//!
//! How long a job sleeps is drawn from a stored run: every evaluated individual's simulated
//! episode length (`stop_time`, settle included; with early stop most are short), which is
//! proportional to its simulated steps, scaled so that the mean is the chosen one. The draw is
//! a hash of the genome's wire message, so a genome sleeps as long wherever and whenever it
//! runs, and the fitness a simulated worker returns is another part of that hash: the GA then
//! selects and mutates as usual, and the makespan's bounds can be computed afterwards from the
//! stores.
//!
//! The report gives slot utilization (busy slot-seconds ÷ slots × makespan), the jobs per
//! second the master sustained, its CPU per job and its peak resident memory, and the makespan
//! against its two lower bounds: the total work ÷ slots, and the longest chain of generations
//! (each generation waits for its longest job).

use crate::service::client::ServiceClient;
use crate::store::{EXPERIMENT_ID_PREFIX, ExperimentState};
use modbots_common::experiment::ExperimentConfig;
use modbots_common::{ControllerKind, Genome, Status};
use modbots_proto::{EncodedRequest, Replies, ResultSender, pb};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Streaming};

/// What to simulate.
#[derive(Debug, Clone)]
pub struct ClusterOptions {
    /// Experiments, the four controllers in turn (seeds 1, 2, … per controller).
    pub experiments: usize,
    /// Only experiments of this controller (seeds 1, 2, …) instead of the four in turn.
    pub controller: Option<ControllerKind>,
    /// Population of every experiment.
    pub population: usize,
    /// Offspring generations of every experiment.
    pub generations: u64,
    /// Simulated workers.
    pub workers: usize,
    /// Slots per simulated worker.
    pub threads: u32,
    /// The mean time a job sleeps.
    pub mean: Duration,
    /// Every this many workers, one is slow (None: none is).
    pub slow_every: Option<usize>,
    /// How many times slower a slow worker is.
    pub slow_factor: f64,
    /// The service's admission limit (`modbots serve --max-running`; None: none).
    pub max_running: Option<usize>,
    /// The run whose episode lengths the sleeps are drawn from.
    pub lengths_from: PathBuf,
    /// Where the service's data goes (`service/` and `service.stderr` in it; a fresh directory
    /// under the system's temporary one if None); removed afterwards unless `keep`.
    pub scratch: Option<PathBuf>,
    /// Keep the scratch directory.
    pub keep: bool,
}

/// What the cluster simulation measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ClusterReport {
    /// Experiments run.
    pub experiments: usize,
    /// Their controllers.
    pub controllers: String,
    /// Population of each.
    pub population: usize,
    /// Offspring generations of each.
    pub generations: u64,
    /// Simulated workers × slots.
    pub workers: usize,
    /// Slots per worker.
    pub threads_per_worker: u32,
    /// All slots.
    pub slots: usize,
    /// Mean sleep asked for, ms.
    pub mean_ms: f64,
    /// Mean sleep of the jobs run, ms (on a worker of normal speed).
    pub drawn_mean_ms: f64,
    /// Slow workers, and how many times slower they are.
    pub slow_workers: usize,
    /// How many times slower.
    pub slow_factor: f64,
    /// The service's admission limit: at most this many experiments ran at once (None: no
    /// limit, all of them).
    pub max_running: Option<usize>,
    /// Where the episode lengths came from, and how many there were.
    pub lengths_from: String,
    /// Episode lengths drawn from.
    pub lengths: usize,
    /// Wall seconds from the first submission until every experiment had finished.
    pub makespan_s: f64,
    /// Wall seconds from the first submission until the last was accepted (the experiments
    /// are submitted one after another, as `modbots submit` would; the first run meanwhile).
    pub submitted_s: f64,
    /// Lower bound: the work of every job evaluated ÷ slots.
    pub work_bound_s: f64,
    /// Lower bound: the longest experiment's sum over generations of its longest job.
    pub chain_bound_s: f64,
    /// Makespan ÷ the larger bound.
    pub makespan_over_bound: f64,
    /// Busy slot-seconds ÷ (slots × makespan): every job run counts, straggler copies too.
    pub utilization: f64,
    /// The work of the individuals evaluated ÷ (slots × makespan): copies not counted.
    pub useful_utilization: f64,
    /// Jobs the workers ran (straggler copies included).
    pub jobs_run: u64,
    /// Individuals evaluated (the fitness cache's hits excluded).
    pub individuals_evaluated: u64,
    /// Jobs run per wall second of the makespan.
    pub jobs_per_second: f64,
    /// The master's CPU seconds over the makespan (user + system).
    pub master_cpu_s: f64,
    /// The master's CPU per job run, µs.
    pub master_cpu_us_per_job: f64,
    /// Of the master's CPU, its async runtime's threads' (the threads that outlive the
    /// experiments): the scheduler, gRPC both ways, the service's calls. Seconds.
    pub master_runtime_cpu_s: f64,
    /// The rest of the master's CPU, nearly all of it the experiments' own threads (one per
    /// experiment, gone by the end): the GA, encoding and hashing genomes, the run stores.
    /// Seconds.
    pub master_experiments_cpu_s: f64,
    /// `master_runtime_cpu_s` per job run, µs.
    pub master_runtime_cpu_us_per_job: f64,
    /// `master_experiments_cpu_s` per job run, µs.
    pub master_experiments_cpu_us_per_job: f64,
    /// The master's peak resident memory, MiB.
    pub master_peak_mib: f64,
    /// What the master wrote to storage over the makespan (run stores with their write-ahead
    /// logs, the experiment table), MiB.
    pub master_written_mib: f64,
    /// The same per individual committed (cache hits included), bytes: what an individual
    /// costs the disk, all copies of its rows and pages included. These are bytes written into
    /// files (`write_bytes`): a write-ahead log deleted before it reached the disk still
    /// counts, and a scratch directory on tmpfs counts nothing.
    pub master_written_bytes_per_individual: f64,
    /// This process's CPU seconds over the makespan (the simulated workers and the client).
    pub workers_cpu_s: f64,
    /// `EvaluateStream` calls the workers were sent, and job messages on them.
    pub calls: u64,
    /// Messages of jobs.
    pub messages: u64,
    /// Mean jobs per message.
    pub jobs_per_message: f64,
    /// Replies the workers sent (each carries the results ready together).
    pub replies: u64,
    /// Mean results per reply.
    pub results_per_reply: f64,
    /// Utilization in each second from the first submission on, up to the makespan (busy
    /// slot-seconds in that second ÷ slots; the last second is partly past the makespan):
    /// where the idle slots were, at the start, throughout or at the end.
    pub utilization_by_second: Vec<f64>,
}

/// Simulated episode lengths, drawn by a genome's hash.
struct Lengths {
    /// Every evaluated individual's `stop_time` of the source run, sorted.
    stop_times: Vec<f64>,
    /// Sleep seconds per simulated second.
    scale: f64,
}

impl Lengths {
    /// The episode lengths of every evaluated (not cached, not failed) individual of the run in
    /// `dir`, scaled to a mean sleep of `mean`.
    fn from_run(dir: &Path, mean: Duration) -> anyhow::Result<Lengths> {
        let path = dir.join(crate::store::STORE_FILE);
        anyhow::ensure!(
            path.exists(),
            "{} is not a run directory (no {})",
            dir.display(),
            crate::store::STORE_FILE
        );
        let store = crate::store::RunStore::open_read_only(&path)?;
        let mut stop_times: Vec<f64> = store
            .all_individuals()?
            .into_iter()
            .filter(|i| !i.cached && i.evaluation.status == Status::Ok)
            .map(|i| i.evaluation.stop_time)
            .collect();
        store.close()?;
        anyhow::ensure!(
            !stop_times.is_empty(),
            "the run in {} has no evaluated individual to draw episode lengths from",
            dir.display()
        );
        stop_times.sort_by(f64::total_cmp);
        let mean_stop = stop_times.iter().sum::<f64>() / stop_times.len() as f64;
        anyhow::ensure!(
            mean_stop > 0.0,
            "the run in {} has only empty episodes",
            dir.display()
        );
        Ok(Lengths {
            scale: mean.as_secs_f64() / mean_stop,
            stop_times,
        })
    }

    /// The longest episode length drawn from.
    fn longest(&self) -> f64 {
        self.stop_times.last().copied().unwrap_or(0.0)
    }

    /// The episode length (simulated seconds) and the sleep for a genome of hash `key`.
    fn draw(&self, key: u64) -> (f64, Duration) {
        let at = ((u128::from(key) * self.stop_times.len() as u128) >> 64) as usize;
        let stop = self.stop_times[at];
        (stop, Duration::from_secs_f64(stop * self.scale))
    }
}

/// A hash of a genome's wire message (its bytes as the master sent them): what a simulated
/// job's length and fitness come from. Stable across builds and machines, unlike the standard
/// library's hasher. Eight bytes at a time (little-endian words, the last one padded with
/// zeros and the length mixed in), each multiplied in as FNV-1a does a byte, then mixed by
/// SplitMix64's finalizer so that every bit of the result depends on every word. FNV-1a byte
/// by byte was a fifth of this process's CPU: one dependent multiplication per byte of genome
/// (8.3 KB for a centralized one), on the cores the master is measured on.
fn genome_key(wire: &[u8]) -> u64 {
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let (words, tail) = wire.as_chunks::<8>();
    let mut last = [0u8; 8];
    last[..tail.len()].copy_from_slice(tail);
    let mut h = words
        .iter()
        .chain([&last])
        .fold(0xcbf2_9ce4_8422_2325, |h: u64, w| {
            (h ^ u64::from_le_bytes(*w)).wrapping_mul(PRIME)
        });
    h = (h ^ wire.len() as u64).wrapping_mul(PRIME);
    // SplitMix64's finalizer.
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

/// A `modbots.v1.Genome` message read only as far as its module count: what a simulated worker
/// needs of a genome besides its hash. Every other field is skipped unread.
#[derive(Clone, PartialEq, prost::Message)]
struct ModuleList {
    #[prost(message, repeated, tag = "3")]
    modules: Vec<Skipped>,
}

/// A message whose fields are all skipped.
#[derive(Clone, PartialEq, prost::Message)]
struct Skipped {}

/// The module count of the genome whose wire message is `wire`.
fn module_count(wire: &[u8]) -> Result<usize, tonic::Status> {
    use prost::Message;
    ModuleList::decode(wire)
        .map(|m| m.modules.len())
        .map_err(|e| tonic::Status::invalid_argument(format!("a job's genome is malformed: {e}")))
}

/// The simulated fitness of a genome of hash `key`: in [0, 10), from bits the length does not
/// use.
fn simulated_fitness(key: u64) -> f64 {
    (key & ((1 << 53) - 1)) as f64 / (1u64 << 53) as f64 * 10.0
}

/// What the simulated workers did, together.
#[derive(Default)]
struct Tally {
    jobs: AtomicU64,
    busy_ns: AtomicU64,
    /// Busy slot-nanoseconds in each second since `origin` (set when the first experiment is
    /// submitted): the utilization's course over the makespan.
    timeline: Mutex<Vec<u64>>,
    origin: std::sync::OnceLock<Instant>,
    calls: AtomicU64,
    messages: AtomicU64,
    replies: AtomicU64,
}

impl Tally {
    /// Adds a job's time on its slot, from `start` to `end`, to the seconds it spans.
    fn record(&self, start: Instant, end: Instant) {
        let Some(origin) = self.origin.get() else {
            return;
        };
        let ns = |t: Instant| t.saturating_duration_since(*origin).as_nanos() as u64;
        let (mut from, to) = (ns(start), ns(end));
        let mut timeline = self
            .timeline
            .lock()
            .expect("the timeline's lock is never poisoned");
        while from < to {
            let second = (from / 1_000_000_000) as usize;
            let until = to.min((second as u64 + 1) * 1_000_000_000);
            if timeline.len() <= second {
                timeline.resize(second + 1, 0);
            }
            timeline[second] += until - from;
            from = until;
        }
    }
}

/// A job that has reached a simulated worker, for its slots ([`run_slots`]).
struct Arrival {
    id: String,
    /// How long it sleeps once it has a slot.
    sleep: Duration,
    result: pb::EvalResult,
    /// Its call's results.
    results: ResultSender,
    /// Its call's jobs not yet started (a job no longer in it is skipped).
    unstarted: Arc<Mutex<HashSet<String>>>,
    arrived: tokio::time::Instant,
}

/// A job on a slot, until its sleep ends.
struct Running {
    end: tokio::time::Instant,
    /// Arrival order, so that jobs ending at the same instant end in it.
    seq: u64,
    job: Arrival,
}

impl PartialEq for Running {
    fn eq(&self, other: &Self) -> bool {
        (self.end, self.seq) == (other.end, other.seq)
    }
}

impl Eq for Running {}

impl PartialOrd for Running {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Running {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.end, self.seq).cmp(&(other.end, other.seq))
    }
}

/// A simulated worker's `threads` slots: jobs start in arrival order over all its calls, each
/// once a slot is free, sleep, and send their results. A slot is free from the instant its
/// job's sleep ends, not from when this task wakes to see it (on a machine as loaded as this
/// benchmark's, a timer fires milliseconds late): the next job's sleep is counted from the end
/// of the last one, as a real worker starts its next episode (a lookahead job it holds) the
/// moment the last one ends. Only the results are sent late, as a real worker's replies
/// reach the master after a delay. Ends when every sender of `arrivals` has gone (the
/// benchmark's end), dropping the jobs it still holds.
///
/// A job's start may be dated back to when its slot became free, and a cancellation that
/// arrives between that instant and this task's seeing the job still skips it: a real worker
/// would have started it. Cancellations are of straggler copies, rare here.
async fn run_slots(
    threads: usize,
    mut arrivals: tokio::sync::mpsc::UnboundedReceiver<Arrival>,
    tally: Arc<Tally>,
) {
    let mut waiting: std::collections::VecDeque<Arrival> = Default::default();
    // The free slots, each with the instant it became free.
    let mut free = vec![tokio::time::Instant::now(); threads];
    let mut running: std::collections::BinaryHeap<std::cmp::Reverse<Running>> = Default::default();
    let mut seq = 0;
    loop {
        while !free.is_empty() {
            let Some(job) = waiting.pop_front() else {
                break;
            };
            // A job cancelled, or whose call was dropped, before it started is skipped.
            if !lock(&job.unstarted).remove(&job.id) || job.results.is_closed() {
                continue;
            }
            let (slot, &since) = free
                .iter()
                .enumerate()
                .min_by_key(|&(_, t)| *t)
                .expect("a free slot");
            free.swap_remove(slot);
            let start = since.max(job.arrived);
            let end = start + job.sleep;
            tally.record(start.into_std(), end.into_std());
            running.push(std::cmp::Reverse(Running { end, seq, job }));
            seq += 1;
        }
        let next_end = running.peek().map(|r| r.0.end);
        tokio::select! {
            arrival = arrivals.recv() => match arrival {
                Some(job) => waiting.push_back(job),
                None => return,
            },
            () = tokio::time::sleep_until(next_end.unwrap_or_else(tokio::time::Instant::now)),
                if next_end.is_some() => {
                let now = tokio::time::Instant::now();
                while running.peek().is_some_and(|r| r.0.end <= now) {
                    let std::cmp::Reverse(Running { end, job, .. }) =
                        running.pop().expect("a job that has ended");
                    tally.jobs.fetch_add(1, Ordering::Relaxed);
                    tally
                        .busy_ns
                        .fetch_add(job.sleep.as_nanos() as u64, Ordering::Relaxed);
                    let _ = job.results.send(Ok(job.result));
                    free.push(end);
                }
            }
        }
    }
}

/// A simulated worker, whose jobs sleep. Its clones share its slots and tally (one per call).
#[derive(Clone)]
struct SimWorker {
    threads: u32,
    /// Its slots' task ([`run_slots`]), which every call's jobs go to.
    slots: tokio::sync::mpsc::UnboundedSender<Arrival>,
    /// How many times the drawn length a job takes here.
    factor: f64,
    lengths: Arc<Lengths>,
    tally: Arc<Tally>,
}

impl SimWorker {
    /// Queues every job of a message; each sends its result on `results` when it has slept.
    /// `unstarted` holds the call's jobs not yet started; the message's cancellations leave it,
    /// and a job no longer in it when it gets a slot is skipped, as a real worker skips it.
    fn enqueue(
        &self,
        message: &EncodedRequest,
        results: &ResultSender,
        unstarted: &Arc<Mutex<HashSet<String>>>,
    ) -> Result<(), tonic::Status> {
        self.tally.messages.fetch_add(1, Ordering::Relaxed);
        for job in &message.jobs {
            if job.genome.is_empty() {
                return Err(tonic::Status::invalid_argument("a job without a genome"));
            }
            let key = genome_key(&job.genome);
            let (stop_time, sleep) = self.lengths.draw(key);
            let modules = module_count(&job.genome)?;
            let evaluation = modbots_common::Evaluation {
                status: Status::Ok,
                fitness: Some(simulated_fitness(key)),
                expressed: (0..modules).collect(),
                genome_modules: modules,
                // The source run's longest episode is its full one.
                early_stopped: stop_time < self.lengths.longest(),
                stop_time,
                sim_steps: None,
            };
            let sleep = sleep.mul_f64(self.factor);
            let result = modbots_proto::evaluation_to_proto(
                &job.job_id,
                &evaluation,
                sleep.as_secs_f64() * 1e3,
            );
            lock(unstarted).insert(job.job_id.clone());
            let arrival = Arrival {
                id: job.job_id.clone(),
                sleep,
                result,
                results: results.clone(),
                unstarted: unstarted.clone(),
                arrived: tokio::time::Instant::now(),
            };
            if self.slots.send(arrival).is_err() {
                return Err(tonic::Status::unavailable(
                    "the simulated worker has stopped",
                ));
            }
        }
        Ok(())
    }

    /// Serves one `EvaluateStream` call: queues each message's jobs, skips the ones it
    /// cancels, and streams the results as they come, those ready together in one reply
    /// ([`Replies`]); a malformed message ends the call with its error. All as on a real
    /// worker.
    fn evaluate_stream(
        &self,
        request: Request<Streaming<EncodedRequest>>,
    ) -> Response<CountedReplies> {
        self.tally.calls.fetch_add(1, Ordering::Relaxed);
        let mut requests = request.into_inner();
        let (tx, replies) = Replies::channel();
        let worker = self.clone();
        tokio::spawn(async move {
            let unstarted = Arc::default();
            while let Some(message) = requests.next().await {
                let queued = message.and_then(|m| {
                    worker.enqueue(&m, &tx, &unstarted)?;
                    let mut unstarted = lock(&unstarted);
                    for id in &m.cancel {
                        unstarted.remove(id);
                    }
                    Ok(())
                });
                if let Err(status) = queued {
                    let _ = tx.send(Err(status));
                    return;
                }
            }
        });
        Response::new(CountedReplies(replies, self.tally.clone()))
    }
}

/// A call's replies, counted in the tally, so that the report says how the results came back
/// as well as how the jobs went out.
struct CountedReplies(Replies, Arc<Tally>);

impl tokio_stream::Stream for CountedReplies {
    type Item = <Replies as tokio_stream::Stream>::Item;

    fn poll_next(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Self::Item>> {
        let polled = std::pin::Pin::new(&mut self.0).poll_next(cx);
        if let std::task::Poll::Ready(Some(Ok(_))) = polled {
            self.1.replies.fetch_add(1, Ordering::Relaxed);
        }
        polled
    }
}

/// The simulated worker's gRPC service, `modbots.v1.Evaluator`: `EvaluateStream` and `Info`
/// (a simulated worker takes no `Evaluate` calls, and the master makes none). Hand-routed
/// rather than generated so that a job's genome stays the bytes it arrived as
/// ([`EncodedRequest`], the same message with the genome as a `bytes` field): decoding every
/// genome into a message and encoding it again to hash it was a quarter of this process's CPU,
/// which shares the machine with the master being measured.
#[derive(Clone)]
struct SimService(SimWorker);

impl tonic::server::NamedService for SimService {
    const NAME: &'static str = pb::evaluator_server::SERVICE_NAME;
}

/// The largest message a simulated worker accepts, as a real worker.
const MAX_MESSAGE: usize = 256 << 20;

impl<B> tonic::codegen::Service<tonic::codegen::http::Request<B>> for SimService
where
    B: tonic::codegen::Body + Send + 'static,
    B::Error: Into<tonic::codegen::StdError> + Send + 'static,
{
    type Response = tonic::codegen::http::Response<tonic::body::Body>;
    type Error = std::convert::Infallible;
    type Future = tonic::codegen::BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(
        &mut self,
        _: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), Self::Error>> {
        std::task::Poll::Ready(Ok(()))
    }

    fn call(&mut self, request: tonic::codegen::http::Request<B>) -> Self::Future {
        let worker = self.0.clone();
        match request.uri().path() {
            modbots_proto::EVALUATE_STREAM_PATH => Box::pin(async move {
                let codec = tonic_prost::ProstCodec::<pb::EvaluateReply, EncodedRequest>::default();
                let mut grpc = tonic::server::Grpc::new(codec)
                    .apply_max_message_size_config(Some(MAX_MESSAGE), None);
                Ok(grpc.streaming(StreamCall(worker), request).await)
            }),
            "/modbots.v1.Evaluator/Info" => Box::pin(async move {
                let codec = tonic_prost::ProstCodec::<pb::InfoResponse, pb::InfoRequest>::default();
                Ok(tonic::server::Grpc::new(codec)
                    .unary(InfoCall(worker.threads), request)
                    .await)
            }),
            _ => Box::pin(async {
                Ok(tonic::Status::unimplemented(
                    "a simulated worker serves EvaluateStream and Info only",
                )
                .into_http())
            }),
        }
    }
}

/// An `EvaluateStream` call to a simulated worker.
struct StreamCall(SimWorker);

impl tonic::server::StreamingService<EncodedRequest> for StreamCall {
    type Response = pb::EvaluateReply;
    type ResponseStream = CountedReplies;
    type Future = std::future::Ready<Result<Response<Self::ResponseStream>, tonic::Status>>;

    fn call(&mut self, request: Request<Streaming<EncodedRequest>>) -> Self::Future {
        std::future::ready(Ok(self.0.evaluate_stream(request)))
    }
}

/// An `Info` call to a simulated worker of this many slots.
struct InfoCall(u32);

impl tonic::server::UnaryService<pb::InfoRequest> for InfoCall {
    type Response = pb::InfoResponse;
    type Future = std::future::Ready<Result<Response<pb::InfoResponse>, tonic::Status>>;

    fn call(&mut self, _: Request<pb::InfoRequest>) -> Self::Future {
        std::future::ready(Ok(super::info_response("simulated", self.0)))
    }
}

fn lock(unstarted: &Mutex<HashSet<String>>) -> std::sync::MutexGuard<'_, HashSet<String>> {
    unstarted
        .lock()
        .expect("a simulated call's jobs' lock is never poisoned")
}

/// The `modbots serve` child: killed if the benchmark ends early.
struct Master {
    child: std::process::Child,
}

impl Master {
    /// Starts `modbots serve` on a loopback port of the system's choosing with `data`, with no
    /// local workers and the admission limit `max_running` (if any); it logs to
    /// `data/serve.log`, and its standard error goes to `data.stderr`.
    fn start(data: &Path, max_running: Option<usize>) -> anyhow::Result<Master> {
        let stderr = std::fs::File::create(data.with_extension("stderr"))?;
        let mut command = std::process::Command::new(std::env::current_exe()?);
        command
            .args([
                "serve",
                "--local-workers",
                "0",
                "--listen",
                "127.0.0.1:0",
                "--data",
            ])
            .arg(data);
        if let Some(m) = max_running {
            command.arg("--max-running").arg(m.to_string());
        }
        let child = command
            .env_remove("MODBOTS_TOKEN")
            .stdout(std::process::Stdio::null())
            .stderr(stderr)
            .spawn()
            .map_err(|e| anyhow::anyhow!("cannot start modbots serve: {e}"))?;
        Ok(Master { child })
    }

    /// User + system CPU seconds so far, and the peak resident memory in MiB.
    fn usage(&self) -> anyhow::Result<(f64, f64)> {
        let pid = self.child.id();
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map_err(|e| anyhow::anyhow!("cannot read the master's CPU time (Linux only): {e}"))?;
        let cpu = stat_cpu(&stat).ok_or_else(|| anyhow::anyhow!("short /proc/{pid}/stat"))?;
        let peak_kib: f64 = proc_field(pid, "status", "VmHWM", "kB")?;
        Ok((cpu, peak_kib / 1024.0))
    }

    /// The master's threads alive now, each with its name and CPU seconds so far.
    fn threads(&self) -> anyhow::Result<ThreadCpu> {
        thread_cpu(self.child.id())
    }

    /// Bytes the master has caused to be written to storage so far (`write_bytes` of
    /// `/proc/<pid>/io`: its run stores, their write-ahead logs and the experiment table, not
    /// its sockets).
    fn written(&self) -> anyhow::Result<u64> {
        proc_field(self.child.id(), "io", "write_bytes", "")
    }

    /// Asks the master to stop (SIGTERM) and waits for it.
    fn stop(mut self) -> anyhow::Result<()> {
        // SAFETY: signalling our own child by its pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let status = self.child.wait()?;
        anyhow::ensure!(status.success(), "modbots serve exited with {status}");
        Ok(())
    }
}

/// The value of the line `key: value unit` of `/proc/<pid>/<file>` (Linux only).
fn proc_field<T: std::str::FromStr>(
    pid: u32,
    file: &str,
    key: &str,
    unit: &str,
) -> anyhow::Result<T> {
    let path = format!("/proc/{pid}/{file}");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| anyhow::anyhow!("cannot read {path} (Linux only): {e}"))?;
    text.lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches(unit).trim().parse().ok())
        .ok_or_else(|| anyhow::anyhow!("no {key} in {path}"))
}

impl Drop for Master {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// This process's user + system CPU seconds.
fn own_cpu() -> f64 {
    // SAFETY: getrusage writes into the struct it is given.
    let usage = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        u
    };
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    seconds(usage.ru_utime) + seconds(usage.ru_stime)
}

/// User + system CPU seconds in a `/proc` `stat` line of a process or thread.
fn stat_cpu(stat: &str) -> Option<f64> {
    // Fields after the command name (which may hold spaces) in parentheses; utime and stime
    // are the 14th and 15th fields, and the 3rd is the first after the name.
    let (_, rest) = stat.rsplit_once(')')?;
    let mut fields = rest.split_whitespace().skip(11);
    let utime: f64 = fields.next()?.parse().ok()?;
    let stime: f64 = fields.next()?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let per_second = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some((utime + stime) / per_second)
}

/// The name of a thread in its `/proc` `stat` line (between the first `(` and the last `)`).
fn stat_name(stat: &str) -> Option<&str> {
    let (_, rest) = stat.split_once('(')?;
    Some(rest.rsplit_once(')')?.0)
}

/// A process's threads: by thread id, each one's name and CPU seconds so far.
type ThreadCpu = std::collections::HashMap<u64, (String, f64)>;

/// Every thread of process `pid` alive now. A thread that ends while they are read is left
/// out.
fn thread_cpu(pid: u32) -> anyhow::Result<ThreadCpu> {
    let tasks = format!("/proc/{pid}/task");
    let mut threads = ThreadCpu::new();
    let entries = std::fs::read_dir(&tasks)
        .map_err(|e| anyhow::anyhow!("cannot list the master's threads in {tasks}: {e}"))?;
    for entry in entries {
        let entry = entry?;
        let Some(tid) = entry.file_name().to_str().and_then(|t| t.parse().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else {
            continue;
        };
        if let (Some(name), Some(cpu)) = (stat_name(&stat), stat_cpu(&stat)) {
            threads.insert(tid, (name.to_string(), cpu));
        }
    }
    Ok(threads)
}

/// The CPU seconds between `before` and `after` of the threads alive at `after` that are not
/// an experiment's (the service names each experiment's thread by its id, which begins with
/// [`EXPERIMENT_ID_PREFIX`]): the runtime's. Threads that started in between count from zero.
fn runtime_cpu_since(before: &ThreadCpu, after: &ThreadCpu) -> f64 {
    after
        .iter()
        .filter(|(_, (name, _))| !name.starts_with(EXPERIMENT_ID_PREFIX))
        .map(|(tid, (_, now))| now - before.get(tid).map_or(0.0, |(_, then)| *then))
        .sum()
}

/// Serves the simulated workers on loopback and joins each to `master`. Their servers and
/// heartbeats run on tasks of the current runtime until the tasks returned are aborted.
async fn start_workers(
    options: &ClusterOptions,
    lengths: Arc<Lengths>,
    tally: Arc<Tally>,
    master: &str,
) -> anyhow::Result<tokio::task::JoinSet<()>> {
    let mut tasks = tokio::task::JoinSet::new();
    for w in 0..options.workers {
        let slow = options.slow_every.is_some_and(|k| w % k == k - 1);
        let (slots, arrivals) = tokio::sync::mpsc::unbounded_channel();
        tasks.spawn(run_slots(options.threads as usize, arrivals, tally.clone()));
        let worker = SimWorker {
            threads: options.threads,
            slots,
            factor: if slow { options.slow_factor } else { 1.0 },
            lengths: lengths.clone(),
            tally: tally.clone(),
        };
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let address = listener.local_addr()?.to_string();
        let server = modbots_proto::evaluator_server()
            .add_service(SimService(worker))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener));
        tasks.spawn(async move {
            let _ = server.await;
        });
        let (master, threads) = (master.to_string(), options.threads as usize);
        tasks.spawn(async move {
            let refused = modbots_proto::join::join(master, address, threads, None).await;
            tracing::error!("a simulated worker was refused: {refused}");
        });
    }
    Ok(tasks)
}

/// Runs the campaign on the simulated cluster and measures it.
pub async fn cluster(options: ClusterOptions) -> anyhow::Result<ClusterReport> {
    anyhow::ensure!(
        options.experiments > 0 && options.workers > 0 && options.threads > 0,
        "experiments, workers and threads must be at least 1"
    );
    anyhow::ensure!(
        options.slow_factor >= 1.0 && options.slow_factor.is_finite(),
        "--slow-factor must be at least 1, got {}",
        options.slow_factor
    );
    anyhow::ensure!(
        options.slow_every != Some(0),
        "--slow-every must be at least 1"
    );
    let lengths = Arc::new(Lengths::from_run(&options.lengths_from, options.mean)?);
    let scratch = match &options.scratch {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("modbots-bench-cluster-{}", std::process::id())),
    };
    if scratch.join("service").exists() {
        anyhow::bail!(
            "{} already holds a service's data; give an empty --scratch",
            scratch.display()
        );
    }
    std::fs::create_dir_all(&scratch)?;
    let outcome = campaign(&options, lengths.clone(), &scratch).await;
    if !options.keep {
        // Only what this benchmark wrote: a given directory may hold other things.
        let _ = std::fs::remove_dir_all(scratch.join("service"));
        let _ = std::fs::remove_file(scratch.join("service.stderr"));
        if options.scratch.is_none() {
            let _ = std::fs::remove_dir(&scratch);
        }
    }
    outcome
}

/// The part of [`cluster`] that uses the scratch directory.
async fn campaign(
    options: &ClusterOptions,
    lengths: Arc<Lengths>,
    scratch: &Path,
) -> anyhow::Result<ClusterReport> {
    let data = scratch.join("service");
    let master = Master::start(&data, options.max_running)?;
    let log = data.join("serve.log");
    let listen = wait_for_log(&log, Duration::from_secs(30), |text| {
        let (_, rest) = text.split_once("serving experiments on ")?;
        rest.split_once(',').map(|(address, _)| address.to_string())
    })
    .await
    .map_err(|e| {
        e.context(format!(
            "modbots serve did not start serving (see {})",
            data.with_extension("stderr").display()
        ))
    })?;
    let mut client = ServiceClient::connect(Some(&listen), None).await?;
    let tally = Arc::new(Tally::default());
    let mut workers = start_workers(options, lengths.clone(), tally.clone(), &listen).await?;
    wait_for_log(&log, Duration::from_secs(60), |text| {
        (text.matches(" joined (").count() >= options.workers).then_some(())
    })
    .await
    .map_err(|e| {
        e.context(format!(
            "not every one of {} simulated workers joined",
            options.workers
        ))
    })?;

    let (cpu_before, _) = master.usage()?;
    let written_before = master.written()?;
    let threads_before = master.threads()?;
    let own_before = own_cpu();
    let started = Instant::now();
    let _ = tally.origin.set(started);
    let kinds = options
        .controller
        .map_or(ControllerKind::ALL.to_vec(), |k| vec![k]);
    for k in 0..options.experiments {
        let kind = kinds[k % kinds.len()];
        let seed = (k / kinds.len()) as u64 + 1;
        let mut config = ExperimentConfig::paper(kind, seed);
        config.population = options.population;
        config.generations = options.generations;
        client
            .submit(
                format!("bench-cluster-{k}"),
                format!("{kind}-seed{seed}"),
                config.to_toml(),
                1,
            )
            .await
            .map_err(|s| anyhow::anyhow!("submitting experiment {k}: {}", s.message()))?;
    }
    let submitted = started.elapsed().as_secs_f64();
    let ids = loop {
        let list = client
            .list()
            .await
            .map_err(|s| anyhow::anyhow!("listing the experiments: {}", s.message()))?;
        if let Some(failed) = list
            .iter()
            .find(|e| e.state == Some(ExperimentState::Failed))
        {
            anyhow::bail!("experiment {} failed: {}", failed.id, failed.error);
        }
        if list.len() == options.experiments
            && list
                .iter()
                .all(|e| e.state == Some(ExperimentState::Finished))
        {
            break list.into_iter().map(|e| e.id).collect::<Vec<_>>();
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let makespan = started.elapsed().as_secs_f64();
    let (cpu_after, peak_mib) = master.usage()?;
    let written = master.written()? - written_before;
    let runtime_cpu = runtime_cpu_since(&threads_before, &master.threads()?);
    let workers_cpu = own_cpu() - own_before;
    workers.abort_all();
    while workers.join_next().await.is_some() {}
    master.stop()?;

    let Bounds {
        work,
        chain,
        evaluated,
    } = bounds(&data, &ids, &lengths)?;
    let slots = options.workers * options.threads as usize;
    let jobs_run = tally.jobs.load(Ordering::Relaxed);
    let busy = tally.busy_ns.load(Ordering::Relaxed) as f64 * 1e-9;
    let messages = tally.messages.load(Ordering::Relaxed);
    let replies = tally.replies.load(Ordering::Relaxed);
    let slow_workers = options.slow_every.map_or(0, |k| {
        (0..options.workers).filter(|w| w % k == k - 1).count()
    });
    let master_cpu = cpu_after - cpu_before;
    let experiments_cpu = master_cpu - runtime_cpu;
    let per_job_us = |cpu_s: f64| cpu_s / jobs_run.max(1) as f64 * 1e6;
    Ok(ClusterReport {
        experiments: options.experiments,
        controllers: options
            .controller
            .map_or("the four in turn".into(), |k| k.to_string()),
        population: options.population,
        generations: options.generations,
        workers: options.workers,
        threads_per_worker: options.threads,
        slots,
        mean_ms: options.mean.as_secs_f64() * 1e3,
        drawn_mean_ms: work / evaluated.max(1) as f64 * 1e3,
        slow_workers,
        slow_factor: if slow_workers > 0 {
            options.slow_factor
        } else {
            1.0
        },
        max_running: options.max_running,
        lengths_from: options.lengths_from.display().to_string(),
        lengths: lengths.stop_times.len(),
        makespan_s: makespan,
        submitted_s: submitted,
        work_bound_s: work / slots as f64,
        chain_bound_s: chain,
        makespan_over_bound: makespan / (work / slots as f64).max(chain),
        utilization: busy / (slots as f64 * makespan),
        useful_utilization: work / (slots as f64 * makespan),
        jobs_run,
        individuals_evaluated: evaluated,
        jobs_per_second: jobs_run as f64 / makespan,
        master_cpu_s: master_cpu,
        master_cpu_us_per_job: per_job_us(master_cpu),
        master_runtime_cpu_s: runtime_cpu,
        master_experiments_cpu_s: experiments_cpu,
        master_runtime_cpu_us_per_job: per_job_us(runtime_cpu),
        master_experiments_cpu_us_per_job: per_job_us(experiments_cpu),
        master_peak_mib: peak_mib,
        master_written_mib: written as f64 / (1 << 20) as f64,
        // Every experiment finished, so each committed its population in every generation
        // (the fitness cache's hits included, which are rows too).
        master_written_bytes_per_individual: written as f64
            / (options.experiments * options.population * (options.generations as usize + 1)).max(1)
                as f64,
        workers_cpu_s: workers_cpu,
        calls: tally.calls.load(Ordering::Relaxed),
        messages,
        jobs_per_message: jobs_run as f64 / messages.max(1) as f64,
        replies,
        results_per_reply: jobs_run as f64 / replies.max(1) as f64,
        utilization_by_second: tally
            .timeline
            .lock()
            .expect("the timeline's lock is never poisoned")
            .iter()
            // Straggler copies may sleep on after the last experiment has finished.
            .take(makespan.ceil() as usize)
            .map(|&ns| ns as f64 * 1e-9 / slots as f64)
            .collect(),
    })
}

/// Waits until `found` finds what it looks for in the log file `log`, for at most `patience`.
async fn wait_for_log<T>(
    log: &Path,
    patience: Duration,
    found: impl Fn(&str) -> Option<T>,
) -> anyhow::Result<T> {
    let until = Instant::now() + patience;
    loop {
        if let Some(t) = std::fs::read_to_string(log)
            .ok()
            .as_deref()
            .and_then(&found)
        {
            return Ok(t);
        }
        anyhow::ensure!(
            Instant::now() < until,
            "not within {} s (see {})",
            patience.as_secs(),
            log.display()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The makespan's lower bounds, from what the stores hold.
struct Bounds {
    /// Seconds of work of every individual evaluated, on workers of normal speed.
    work: f64,
    /// The longest experiment's sum over its generations of its longest job, seconds.
    chain: f64,
    /// Individuals evaluated.
    evaluated: u64,
}

/// Reads every experiment's store and draws each evaluated individual's sleep again (the
/// stores split over the machine's cores).
fn bounds(data: &Path, ids: &[String], lengths: &Lengths) -> anyhow::Result<Bounds> {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let per_thread = ids.len().div_ceil(cores).max(1);
    let parts: Vec<anyhow::Result<Bounds>> = std::thread::scope(|scope| {
        let handles: Vec<_> = ids
            .chunks(per_thread)
            .map(|chunk| scope.spawn(move || experiments_bounds(data, chunk, lengths)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a bounds thread panicked"))
            .collect()
    });
    let mut all = Bounds {
        work: 0.0,
        chain: 0.0,
        evaluated: 0,
    };
    for part in parts {
        let part = part?;
        all.work += part.work;
        all.chain = all.chain.max(part.chain);
        all.evaluated += part.evaluated;
    }
    Ok(all)
}

/// [`bounds`] over some of the experiments.
fn experiments_bounds(data: &Path, ids: &[String], lengths: &Lengths) -> anyhow::Result<Bounds> {
    let (mut work, mut chain, mut evaluated) = (0.0, 0.0_f64, 0);
    for id in ids {
        let path = data.join("runs").join(id).join(crate::store::STORE_FILE);
        let store = crate::store::RunStore::open_read_only(&path)?;
        let mut longest_chain = 0.0;
        for g in store.generations()? {
            let mut longest = 0.0_f64;
            for i in store.individuals(g.generation)? {
                if i.cached {
                    continue;
                }
                let genome = Genome::from_json(&i.genome)
                    .map_err(|e| anyhow::anyhow!("{id}: a stored genome does not read: {e}"))?;
                let (_, sleep) = lengths.draw(genome_key(&modbots_proto::genome_to_bytes(&genome)));
                work += sleep.as_secs_f64();
                longest = longest.max(sleep.as_secs_f64());
                evaluated += 1;
            }
            longest_chain += longest;
        }
        store.close()?;
        chain = chain.max(longest_chain);
    }
    Ok(Bounds {
        work,
        chain,
        evaluated,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A thread's CPU and name are read from `/proc` as the thread sees them: a thread that
    /// spins for 200 ms of its own CPU is found by its name with that much (less one clock
    /// tick), a thread named as an experiment's is not the runtime's, and a thread that did not
    /// exist before counts from zero.
    #[test]
    fn threads_are_read_with_their_names_and_cpu() {
        fn own_thread_cpu() -> f64 {
            // SAFETY: clock_gettime writes into the struct it is given.
            let t = unsafe {
                let mut t: libc::timespec = std::mem::zeroed();
                libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t);
                t
            };
            t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
        }
        let spin = |name: &str| {
            let (spun, spun_rx) = std::sync::mpsc::channel();
            let (end, end_rx) = std::sync::mpsc::channel::<()>();
            let thread = std::thread::Builder::new()
                .name(name.into())
                .spawn(move || {
                    let mut x = 0u64;
                    while own_thread_cpu() < 0.2 {
                        x = std::hint::black_box(x.wrapping_mul(6364136223846793005) + 1);
                    }
                    spun.send(own_thread_cpu()).unwrap();
                    end_rx.recv().unwrap();
                })
                .unwrap();
            (spun_rx.recv().unwrap(), end, thread)
        };
        let pid = std::process::id();
        let before = thread_cpu(pid).unwrap();
        let (busy_cpu, busy_end, busy) = spin("busy-test");
        let exp_name = format!("{EXPERIMENT_ID_PREFIX}test");
        let (exp_cpu, exp_end, exp) = spin(&exp_name);
        let after = thread_cpu(pid).unwrap();
        let find = |name: &str| {
            after
                .values()
                .find(|(n, _)| n == name)
                .map(|(_, cpu)| *cpu)
                .unwrap_or_else(|| panic!("no thread {name} in /proc/{pid}/task"))
        };
        // SAFETY: sysconf has no preconditions.
        let tick = 1.0 / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
        let busy_seen = find("busy-test");
        let exp_seen = find(&exp_name);
        assert!(
            busy_seen >= 0.2 - tick && busy_seen <= busy_cpu + tick,
            "{busy_seen}"
        );
        assert!(
            exp_seen >= 0.2 - tick && exp_seen <= exp_cpu + tick,
            "{exp_seen}"
        );
        // Of the two, the busy thread is the runtime's, counted whole (it did not exist
        // before), and the experiment's is not.
        let ours: ThreadCpu = after
            .iter()
            .filter(|(_, (name, _))| name.ends_with("-test"))
            .map(|(&tid, t)| (tid, t.clone()))
            .collect();
        assert_eq!(ours.len(), 2);
        assert_eq!(runtime_cpu_since(&before, &ours), busy_seen);
        for (end, thread) in [(busy_end, busy), (exp_end, exp)] {
            end.send(()).unwrap();
            thread.join().unwrap();
        }
    }

    /// The runtime's CPU is what its threads alive at the end spent since the start: a thread
    /// alive then counts from its CPU then, a new one from zero, an experiment's not at all,
    /// and one that ended is gone.
    #[test]
    fn the_runtime_s_cpu_is_its_threads_since_the_start() {
        let threads = |list: &[(u64, &str, f64)]| -> ThreadCpu {
            list.iter()
                .map(|&(tid, name, cpu)| (tid, (name.to_string(), cpu)))
                .collect()
        };
        let before = threads(&[
            (1, "modbots", 0.5),
            (2, "tokio-rt-worker", 2.0),
            (3, "x", 1.0),
        ]);
        let after = threads(&[
            (1, "modbots", 0.75),
            (2, "tokio-rt-worker", 5.0),
            (4, "tokio-rt-worker", 1.5),
            (5, &format!("{EXPERIMENT_ID_PREFIX}0007"), 9.0),
        ]);
        assert_eq!(runtime_cpu_since(&before, &after), 0.25 + 3.0 + 1.5);
    }

    /// The name and the CPU of a `stat` line whose name holds spaces and parentheses.
    #[test]
    fn stat_lines_give_the_name_and_the_cpu() {
        let fields: Vec<String> = (3..=52).map(|i| i.to_string()).collect();
        let line = format!("42 (a (b) c) S {}", fields[1..].join(" "));
        assert_eq!(stat_name(&line), Some("a (b) c"));
        // SAFETY: sysconf has no preconditions.
        let per_second = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
        // utime is field 14 and stime field 15.
        assert_eq!(stat_cpu(&line), Some((14.0 + 15.0) / per_second));
        assert_eq!(stat_cpu("42 (short) S 1 2"), None);
    }

    /// Draws cover the sorted lengths from the first to the last, and the fitness stays in
    /// [0, 10).
    #[test]
    fn draws_span_the_lengths() {
        let lengths = Lengths {
            stop_times: vec![1.0, 2.0, 3.0, 4.0],
            scale: 0.5,
        };
        assert_eq!(lengths.draw(0), (1.0, Duration::from_secs_f64(0.5)));
        assert_eq!(lengths.draw(u64::MAX), (4.0, Duration::from_secs(2)));
        assert_eq!(lengths.draw(1 << 63).0, 3.0);
        assert!(simulated_fitness(u64::MAX) < 10.0);
        assert_eq!(simulated_fitness(0), 0.0);
    }

    /// A simulated worker reads a job's genome from its bytes alone: the module count of the
    /// decoded genome, and the hash of exactly the bytes a decoded and re-encoded message has
    /// (what the master sends is a message's encoding, so a worker that decoded it would draw
    /// the same). A malformed genome is an error saying so.
    #[test]
    fn a_genome_s_bytes_give_its_module_count_and_key() {
        use modbots_common::body::InitialBody;
        use modbots_common::rng::{Rng, Stream};
        use prost::Message;
        for (i, &kind) in ControllerKind::ALL.iter().enumerate() {
            let genome = Genome::random(
                kind,
                &InitialBody::default(),
                &mut Rng::new(
                    3,
                    Stream::Initial {
                        individual: i as u64,
                    },
                ),
            );
            let wire = modbots_proto::genome_to_bytes(&genome);
            assert_eq!(
                module_count(&wire).unwrap(),
                genome.module_count(),
                "{kind}"
            );
            let decoded = pb::Genome::decode(&wire[..]).unwrap();
            assert_eq!(
                genome_key(&wire),
                genome_key(&decoded.encode_to_vec()),
                "{kind}"
            );
        }
        let e = module_count(&[0x1a, 0x05, 0x00]).unwrap_err();
        assert!(e.message().contains("malformed"), "{e}");
    }

    /// The key is a fixed function of the bytes (pinned to values computed by a separate Python
    /// transcription of the definition above, so that a change of it, which changes every
    /// simulated campaign, is seen), depends on bytes in the padded last word and on the
    /// length, and spreads over the whole range: the draws take its top bits, the fitness
    /// its low 53.
    #[test]
    fn the_key_is_pinned_and_depends_on_every_byte() {
        assert_eq!(genome_key(b""), 0x7bc2_1004_6bd6_16cc);
        assert_eq!(genome_key(b"modbots genome"), 0xe58e_3dc2_e979_8664);
        let bytes: Vec<u8> = (0..=255).collect();
        let mut keys = std::collections::HashSet::new();
        for n in 0..bytes.len() {
            assert!(keys.insert(genome_key(&bytes[..n])), "length {n}");
            let mut flipped = bytes[..n].to_vec();
            if let Some(b) = flipped.last_mut() {
                *b ^= 1;
                assert!(keys.insert(genome_key(&flipped)), "flipped at {n}");
            }
        }
        // Zero bytes are not the padding: a message with a trailing zero differs.
        assert_ne!(genome_key(&[1, 2, 3]), genome_key(&[1, 2, 3, 0]));
        let top = keys.iter().filter(|k| *k >> 63 == 1).count();
        let odd = keys.iter().filter(|k| *k & 1 == 1).count();
        for count in [top, odd] {
            // 511 keys: a fair bit lands within 4 standard deviations (about 45) of half.
            assert!(
                count.abs_diff(keys.len() / 2) < 46,
                "{count} of {}",
                keys.len()
            );
        }
    }

    /// A simulated worker's slot is free from the instant its job's sleep ends, however late
    /// the slots' task wakes to see it: on one slot, a job of 50 ms and then one of 50 ms
    /// (queued behind it) end at 50 and 100 ms even when the task first runs again at 80 ms;
    /// a job cancelled before it started is skipped, and every result is its own job's.
    #[test]
    fn a_slot_s_next_job_starts_when_the_last_one_s_sleep_ends_not_when_seen() {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .start_paused(true)
            .build()
            .unwrap();
        runtime.block_on(async {
            let tally = Arc::new(Tally::default());
            let (slots, arrivals) = tokio::sync::mpsc::unbounded_channel();
            let task = tokio::spawn(run_slots(1, arrivals, tally.clone()));
            let (results, mut replies) = tokio::sync::mpsc::unbounded_channel();
            let unstarted: Arc<Mutex<HashSet<String>>> = Arc::default();
            let t0 = tokio::time::Instant::now();
            for (id, ms) in [("a", 50), ("cancelled", 10), ("b", 50)] {
                lock(&unstarted).insert(id.to_string());
                slots
                    .send(Arrival {
                        id: id.to_string(),
                        sleep: Duration::from_millis(ms),
                        result: pb::EvalResult {
                            job_id: id.to_string(),
                            ..Default::default()
                        },
                        results: results.clone(),
                        unstarted: unstarted.clone(),
                        arrived: t0,
                    })
                    .unwrap();
            }
            lock(&unstarted).remove("cancelled");
            tokio::task::yield_now().await;
            // The clock jumps to 80 ms before the task runs again: "a" ended 30 ms ago.
            tokio::time::advance(Duration::from_millis(80)).await;
            let first = replies.recv().await.unwrap().unwrap();
            assert_eq!(first.job_id, "a");
            tokio::time::advance(Duration::from_millis(19)).await;
            assert!(replies.try_recv().is_err(), "b ends at 100 ms, not before");
            tokio::time::advance(Duration::from_millis(1)).await;
            let second = replies.recv().await.unwrap().unwrap();
            assert_eq!(second.job_id, "b");
            assert_eq!(tokio::time::Instant::now() - t0, Duration::from_millis(100));
            assert_eq!(tally.jobs.load(Ordering::Relaxed), 2);
            assert_eq!(
                tally.busy_ns.load(Ordering::Relaxed),
                100_000_000,
                "busy is the sleeps"
            );
            drop(slots);
            task.await.unwrap();
        });
    }
}
