//! The gRPC link to a worker's `Evaluator` service: the scheduler's transport. Protobuf stops
//! here: jobs go out as `modbots_proto::EncodedJob`s (the genome's bytes as the run loop
//! encoded them), results come back through `modbots_proto::evaluation_from_proto`, which
//! checks them against the genome.
//!
//! With [`Dispatch::Batched`], a link keeps one `EvaluateStream` call open to its worker, shared
//! by every session on it (the pool's dispatcher has one at a time; tests and benchmarks may
//! open several): a session is a number on that call, its jobs go out with ids
//! `"<session>.<job>"`, and a task reading the call's replies routes each result to its
//! session. Jobs waiting to go out together, from any sessions, share a message. A job
//! cancelled, or still unanswered when its session is dropped, is cancelled on the worker
//! (those not started are skipped). When the call ends or fails, every session on it
//! gets the loss, and the next session opens a new call. [`Dispatch::PerJob`], one `Evaluate`
//! call per job, is how the scheduler worked before; `modbots bench-scheduler` measures it
//! beside the batched one, and a worker that does not serve `EvaluateStream` is spoken to that
//! way.

use super::link::{Job, Link, Lost, Session};
use anyhow::{Context, bail};
use modbots_common::{Evaluation, ModelVersion, model};
use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_proto::{EncodedJob, EncodedRequest, JobClient, evaluation_from_proto};
use std::collections::HashMap;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context as TaskContext, Poll};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinSet;
use tokio_stream::Stream;
use tonic::transport::Endpoint;

/// The largest message the master accepts from a worker.
const MAX_DECODING: usize = 64 << 20;
/// The largest message the master sends (the worker's limit is 256 MiB).
const MAX_ENCODING: usize = 256 << 20;

/// The most jobs in one message: far under the worker's 256 MiB message limit even for large
/// centralized genomes (a random initial one is about 18 KB on the wire).
const MAX_JOBS_PER_MESSAGE: usize = 64;

/// How jobs travel to a worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dispatch {
    /// One `EvaluateStream` call per worker, shared by all sessions, several jobs per message.
    Batched,
    /// One `Evaluate` call per job.
    PerJob,
}

/// The gRPC client to a worker, presenting the master's token. Its clones share the worker's
/// open `EvaluateStream` call.
#[derive(Clone)]
pub struct GrpcLink {
    client: JobClient,
    dispatch: Dispatch,
    /// Set when the worker answered `EvaluateStream` with `UNIMPLEMENTED` (a build from before
    /// batched dispatch): from then on it gets one call per job.
    per_job_only: Arc<AtomicBool>,
    /// The open call, if any (it may have ended since: sessions then open another). An async
    /// lock, held while a call is opened, so that sessions opening together share one call.
    call: Arc<tokio::sync::Mutex<Option<SharedCall>>>,
}

impl GrpcLink {
    /// The same worker, spoken to with `dispatch` (on a call of its own).
    pub fn dispatching(self, dispatch: Dispatch) -> GrpcLink {
        GrpcLink {
            dispatch,
            call: Arc::default(),
            ..self
        }
    }

    /// Opens an `EvaluateStream` call whose replies a task routes; None when the worker does
    /// not serve the method (it then gets one call per job).
    async fn open_call(&self) -> Result<Option<SharedCall>, Lost> {
        let (out, outgoing) = mpsc::unbounded_channel();
        match self
            .client
            .clone()
            .evaluate_stream(Messages(outgoing))
            .await
        {
            Ok(replies) => {
                let routes = Arc::new(Mutex::new(Routes {
                    open: true,
                    next: 0,
                    sessions: HashMap::new(),
                }));
                let (alive, gone) = oneshot::channel();
                tokio::spawn(read_replies(routes.clone(), replies, gone));
                let out = Arc::new(Outbound { out, _alive: alive });
                Ok(Some(SharedCall { out, routes }))
            }
            Err(status) if status.code() == tonic::Code::Unimplemented => {
                tracing::info!(
                    "a worker does not serve EvaluateStream; it gets one call per job ({})",
                    status.message()
                );
                self.per_job_only.store(true, Ordering::Relaxed);
                Ok(None)
            }
            Err(status) => Err(Lost::Failed(status.to_string())),
        }
    }
}

impl Link for GrpcLink {
    type Session = GrpcSession;

    async fn open(&mut self) -> Result<GrpcSession, Lost> {
        let session = |way| GrpcSession {
            outstanding: HashMap::new(),
            sent_below: 0,
            aborts: HashMap::new(),
            way,
        };
        let per_job = || {
            session(Way::Calls {
                client: self.client.clone(),
                calls: JoinSet::new(),
            })
        };
        if self.dispatch == Dispatch::PerJob || self.per_job_only.load(Ordering::Relaxed) {
            return Ok(per_job());
        }
        let mut call = self.call.lock().await;
        if let Some(joined) = call.as_ref().and_then(SharedCall::join) {
            return Ok(session(joined));
        }
        let Some(opened) = self.open_call().await? else {
            return Ok(per_job());
        };
        let joined = opened.join();
        *call = Some(opened);
        // None only if the new call ended at once: the session is lost like its call.
        joined.map(session).ok_or(Lost::Closed)
    }
}

/// An open `EvaluateStream` call: where its sessions' jobs go out, and its routing table.
struct SharedCall {
    out: Arc<Outbound>,
    routes: Arc<Mutex<Routes>>,
}

/// The sending side of a call, shared by the link and the sessions on the call. Once the last
/// of them is gone, the call's messages end (the worker then ends its replies once it has
/// answered), and its reader stops at once, so a call is not kept open by a worker that
/// never ends it.
struct Outbound {
    out: mpsc::UnboundedSender<Outgoing>,
    _alive: oneshot::Sender<()>,
}

impl Outbound {
    fn send(&self, item: Outgoing) -> Result<(), Lost> {
        self.out.send(item).map_err(|_| Lost::Closed)
    }
}

impl SharedCall {
    /// A new session on the call; None once the call has ended.
    fn join(&self) -> Option<Way> {
        let (deliver, deliveries) = mpsc::unbounded_channel();
        let id = {
            let mut routes = lock(&self.routes);
            if !routes.open {
                return None;
            }
            let id = routes.next;
            routes.next += 1;
            routes.sessions.insert(id, deliver);
            id
        };
        Some(Way::Stream {
            out: self.out.clone(),
            routes: self.routes.clone(),
            id,
            deliveries,
        })
    }
}

/// Which session each result of a call goes to.
struct Routes {
    /// False once the call has ended: no session joins it any more.
    open: bool,
    /// The next session's number.
    next: u64,
    /// The sessions on the call.
    sessions: HashMap<u64, mpsc::UnboundedSender<Delivery>>,
}

/// What a session gets from its call: results of its jobs, or the call's end.
type Delivery = Result<Vec<pb::EvalResult>, Lost>;

fn lock(routes: &Mutex<Routes>) -> std::sync::MutexGuard<'_, Routes> {
    routes
        .lock()
        .expect("a call's routes' lock is never poisoned")
}

/// The session (and the job) a job id of a shared call names.
fn parse_job_id(id: &str) -> Option<(u64, u64)> {
    let (session, job) = id.split_once('.')?;
    Some((session.parse().ok()?, job.parse().ok()?))
}

/// Reads a call's replies and routes each result to its session until the call ends (or
/// `gone` says that no one can send on it any more); then every session on it gets the loss.
/// A result for a session that has ended (an abandoned job's) is dropped; one naming no
/// session the call ever had ends the call as malformed.
async fn read_replies(
    routes: Arc<Mutex<Routes>>,
    mut replies: tonic::Streaming<pb::EvaluateReply>,
    mut gone: oneshot::Receiver<()>,
) {
    let end = loop {
        let reply = tokio::select! {
            reply = replies.message() => reply,
            _ = &mut gone => return,
        };
        let results = match reply {
            Ok(Some(reply)) => reply.results,
            Ok(None) => break Lost::Closed,
            Err(status) => break Lost::Failed(status.to_string()),
        };
        let routes = lock(&routes);
        let mut by_session: HashMap<u64, Vec<pb::EvalResult>> = HashMap::new();
        let mut malformed = None;
        for r in results {
            match parse_job_id(&r.job_id) {
                Some((session, _)) if session < routes.next => {
                    by_session.entry(session).or_default().push(r)
                }
                _ => {
                    malformed = Some(Lost::Malformed(format!(
                        "answered job {:?}, which it does not hold",
                        r.job_id
                    )));
                    break;
                }
            }
        }
        for (session, results) in by_session {
            if let Some(deliver) = routes.sessions.get(&session) {
                let _ = deliver.send(Ok(results));
            }
        }
        if let Some(lost) = malformed {
            // The replies are dropped on return, which ends the call.
            break lost;
        }
    };
    let mut routes = lock(&routes);
    routes.open = false;
    for (_, deliver) in routes.sessions.drain() {
        let _ = deliver.send(Err(end.clone()));
    }
}

/// What goes out on a shared call: a session's job, or a job it abandoned.
enum Outgoing {
    Job(EncodedJob),
    Cancel(String),
}

/// A shared call's outgoing messages: whatever its sessions queued when the transport is
/// ready for the next message, up to [`MAX_JOBS_PER_MESSAGE`] jobs and cancellations together.
struct Messages(mpsc::UnboundedReceiver<Outgoing>);

impl Stream for Messages {
    type Item = EncodedRequest;

    fn poll_next(self: Pin<&mut Self>, cx: &mut TaskContext<'_>) -> Poll<Option<Self::Item>> {
        let mut ready = Vec::new();
        if std::task::ready!(
            self.get_mut()
                .0
                .poll_recv_many(cx, &mut ready, MAX_JOBS_PER_MESSAGE)
        ) == 0
        {
            return Poll::Ready(None);
        }
        let mut message = EncodedRequest::default();
        for item in ready {
            match item {
                Outgoing::Job(job) => message.jobs.push(job),
                Outgoing::Cancel(id) => message.cancel.push(id),
            }
        }
        Poll::Ready(Some(message))
    }
}

/// A session on one worker: the jobs of any batches, each with an id unique on the session.
pub struct GrpcSession {
    /// Jobs sent and neither answered nor cancelled: their module count, which results are
    /// checked against, by id.
    outstanding: HashMap<u64, usize>,
    /// One more than the highest id sent: a result for a lower id that is not outstanding is
    /// of a job answered or cancelled already, and is dropped; one for a higher id is of a job
    /// never sent, and malformed.
    sent_below: u64,
    /// With one call per job, each call's task by its job's id, to cancel it.
    aborts: HashMap<u64, tokio::task::AbortHandle>,
    way: Way,
}

enum Way {
    /// Session `id` on the worker's shared `EvaluateStream` call.
    Stream {
        out: Arc<Outbound>,
        routes: Arc<Mutex<Routes>>,
        id: u64,
        deliveries: mpsc::UnboundedReceiver<Delivery>,
    },
    /// One `Evaluate` call per job, each a task giving its job's id and outcome; dropping
    /// the set cancels them all.
    Calls {
        client: JobClient,
        calls: JoinSet<(u64, Result<pb::EvalResult, Lost>)>,
    },
}

impl GrpcSession {
    /// Checks one result against the job it names, which must have been sent on this session:
    /// None for a job no longer outstanding (answered or cancelled).
    fn accept(&mut self, r: &pb::EvalResult) -> Result<Option<(u64, Evaluation)>, Lost> {
        let id = match &self.way {
            Way::Stream { id, .. } => parse_job_id(&r.job_id)
                .filter(|(session, _)| session == id)
                .map(|(_, job)| job),
            Way::Calls { .. } => {
                let id = r.job_id.parse::<u64>().ok();
                if let Some(id) = id {
                    self.aborts.remove(&id);
                }
                id
            }
        };
        let Some(id) = id.filter(|&id| id < self.sent_below) else {
            return Err(Lost::Malformed(format!(
                "answered job {:?}, which it does not hold",
                r.job_id
            )));
        };
        let Some(modules) = self.outstanding.remove(&id) else {
            return Ok(None);
        };
        evaluation_from_proto(r, modules)
            .map(|e| Some((id, e)))
            .map_err(|e| Lost::Malformed(format!("sent a malformed result ({e})")))
    }
}

impl Drop for GrpcSession {
    /// Leaves the shared call, cancelling the jobs the worker still holds for the session.
    fn drop(&mut self) {
        if let Way::Stream {
            out, routes, id, ..
        } = &self.way
        {
            lock(routes).sessions.remove(id);
            for job in self.outstanding.keys() {
                let _ = out.send(Outgoing::Cancel(format!("{id}.{job}")));
            }
        }
    }
}

impl Session for GrpcSession {
    fn packs_jobs(&self) -> bool {
        matches!(self.way, Way::Stream { .. })
    }

    fn send(&mut self, jobs: &[Job<'_>]) -> Result<(), Lost> {
        for job in jobs {
            self.outstanding.insert(job.id, job.modules);
            self.sent_below = self.sent_below.max(job.id + 1);
        }
        match &mut self.way {
            Way::Stream { out, id, .. } => {
                for j in jobs {
                    let job = EncodedJob::new(format!("{id}.{}", j.id), j.genome, j.settings);
                    out.send(Outgoing::Job(job))?;
                }
                Ok(())
            }
            Way::Calls { client, calls } => {
                for job in jobs {
                    let message = EncodedJob::new(job.id.to_string(), job.genome, job.settings);
                    let mut client = client.clone();
                    let job_id = job.id;
                    let handle = calls.spawn(async move {
                        let outcome = async {
                            let id = message.job_id.clone();
                            let mut results = client
                                .evaluate(EncodedRequest {
                                    jobs: vec![message],
                                    cancel: Vec::new(),
                                })
                                .await
                                .map_err(|s| Lost::Failed(s.to_string()))?;
                            match results.message().await {
                                Ok(Some(r)) if r.job_id == id => Ok(r),
                                Ok(Some(r)) => Err(Lost::Malformed(format!(
                                    "answered job {id} with job {}",
                                    r.job_id
                                ))),
                                Ok(None) => Err(Lost::Closed),
                                Err(status) => Err(Lost::Failed(status.to_string())),
                            }
                        };
                        (job_id, outcome.await)
                    });
                    self.aborts.insert(job.id, handle);
                }
                Ok(())
            }
        }
    }

    fn cancel(&mut self, ids: &[u64]) {
        for id in ids {
            if self.outstanding.remove(id).is_none() {
                continue;
            }
            match &mut self.way {
                Way::Stream {
                    out, id: session, ..
                } => {
                    let _ = out.send(Outgoing::Cancel(format!("{session}.{id}")));
                }
                Way::Calls { .. } => {
                    if let Some(call) = self.aborts.remove(id) {
                        call.abort();
                    }
                }
            }
        }
    }

    async fn receive(&mut self) -> Result<Vec<(u64, Evaluation)>, Lost> {
        loop {
            let results = match &mut self.way {
                Way::Stream { deliveries, .. } => match deliveries.recv().await {
                    Some(delivery) => delivery?,
                    None => return Err(Lost::Closed),
                },
                Way::Calls { calls, .. } => match calls.join_next().await {
                    // The call of a job cancelled meanwhile: whatever it ended with is dropped.
                    Some(Ok((id, _))) if !self.outstanding.contains_key(&id) => {
                        self.aborts.remove(&id);
                        continue;
                    }
                    Some(Ok((_, result))) => vec![result?],
                    // A call cancelled with its job.
                    Some(Err(e)) if e.is_cancelled() => continue,
                    Some(Err(panic)) => return Err(Lost::Failed(panic.to_string())),
                    // Nothing in flight: nothing will arrive.
                    None => std::future::pending().await,
                },
            };
            let mut answers = Vec::with_capacity(results.len());
            for r in &results {
                answers.extend(self.accept(r)?);
            }
            if !answers.is_empty() {
                return Ok(answers);
            }
        }
    }
}

/// Connects to `address` presenting `token`, and checks that the worker runs this build's
/// model version. Returns the link (batched dispatch) and the worker's thread count.
pub async fn dial(address: &str, token: Option<&Token>) -> anyhow::Result<(GrpcLink, usize)> {
    let endpoint = Endpoint::from_shared(modbots_proto::uri(address))
        .with_context(|| format!("bad worker address {address:?}"))?;
    let channel = modbots_proto::evaluator_endpoint(endpoint)
        .connect_timeout(Duration::from_secs(10))
        .tcp_nodelay(true)
        .connect()
        .await
        .with_context(|| format!("cannot connect to worker {address}"))?;
    let presented = PresentToken::new(token);
    let mut info_client = EvaluatorClient::with_interceptor(channel.clone(), presented.clone())
        .max_decoding_message_size(MAX_DECODING);
    let info = match info_client.info(pb::InfoRequest {}).await {
        Ok(info) => info.into_inner(),
        Err(status) if status.code() == tonic::Code::Unauthenticated => bail!(
            "worker {address} refused this master: {} (give `modbots` the worker's token with --token-file FILE or {})",
            status.message(),
            modbots_proto::auth::TOKEN_ENV
        ),
        Err(status) => bail!("worker {address}: Info failed: {status}"),
    };
    let ours = ModelVersion::CURRENT;
    if !ours.accepts(&info.engine_fingerprint) {
        bail!(
            "worker {address} runs {}, this master {ours}: its results would differ, so it is refused (use the same model version for master and workers)",
            model::describe(&info.engine_fingerprint)
        );
    }
    if info.wire_revision != modbots_proto::WIRE_REVISION {
        bail!(
            "worker {address} reads genomes in wire revision {} and this master sends revision {}: it would read their networks differently, so it is refused (build master and workers from the same version; 0 means a worker built before networks travelled as columns)",
            info.wire_revision,
            modbots_proto::WIRE_REVISION
        );
    }
    let link = GrpcLink {
        client: JobClient::new(channel, presented, MAX_DECODING, MAX_ENCODING),
        dispatch: Dispatch::Batched,
        per_job_only: Arc::new(AtomicBool::new(false)),
        call: Arc::default(),
    };
    Ok((link, info.threads.max(1) as usize))
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::rng::{Rng, Stream as RngStream};
    use modbots_common::{ControllerKind, EvalSettings, Genome};
    use modbots_proto::WireGenome;
    use modbots_proto::pb::evaluator_server::Evaluator;
    use tokio_stream::StreamExt;
    use tokio_stream::wrappers::ReceiverStream;
    use tonic::{Request, Response, Status, Streaming};

    /// What the recording worker saw, over all its calls.
    #[derive(Default)]
    struct Seen {
        calls: usize,
        jobs: Vec<String>,
        cancelled: Vec<String>,
    }

    /// A worker that answers at once every job whose index (after the session's number) is
    /// even, holds the odd ones, and ends the call it is on when a job of index 99 arrives.
    #[derive(Clone)]
    struct Recording(Arc<Mutex<Seen>>);

    #[tonic::async_trait]
    impl Evaluator for Recording {
        type EvaluateStream = ReceiverStream<Result<pb::EvalResult, Status>>;
        type EvaluateStreamStream = ReceiverStream<Result<pb::EvaluateReply, Status>>;

        async fn evaluate(
            &self,
            _: Request<pb::EvaluateRequest>,
        ) -> Result<Response<Self::EvaluateStream>, Status> {
            Err(Status::unimplemented("jobs come on EvaluateStream"))
        }

        async fn evaluate_stream(
            &self,
            request: Request<Streaming<pb::EvaluateRequest>>,
        ) -> Result<Response<Self::EvaluateStreamStream>, Status> {
            self.0.lock().unwrap().calls += 1;
            let mut requests = request.into_inner();
            let (tx, rx) = tokio::sync::mpsc::channel(64);
            let seen = self.0.clone();
            tokio::spawn(async move {
                while let Some(Ok(mut message)) = requests.next().await {
                    let hang_up = message.jobs.iter().any(|j| j.job_id.ends_with(".99"));
                    {
                        let mut seen = seen.lock().unwrap();
                        seen.jobs
                            .extend(message.jobs.iter().map(|j| j.job_id.clone()));
                        seen.cancelled.append(&mut message.cancel);
                    }
                    if hang_up {
                        return;
                    }
                    message
                        .jobs
                        .retain(|j| parse_job_id(&j.job_id).is_some_and(|(_, i)| i % 2 == 0));
                    let results = crate::bench::null_results(&message).unwrap();
                    if !results.is_empty()
                        && tx.send(Ok(pb::EvaluateReply { results })).await.is_err()
                    {
                        return;
                    }
                }
            });
            Ok(Response::new(ReceiverStream::new(rx)))
        }

        async fn info(
            &self,
            _: Request<pb::InfoRequest>,
        ) -> Result<Response<pb::InfoResponse>, Status> {
            Ok(crate::bench::info_response("recording", 4))
        }
    }

    /// Sessions opened together or one after another share one `EvaluateStream` call, each
    /// getting only its own results; a session dropped with jobs unanswered cancels them on the
    /// worker; when the call ends, the sessions on it are lost and the next one opens a new call.
    #[test]
    fn sessions_share_one_call_cancel_what_they_abandon_and_survive_its_end() {
        let seen = Arc::new(Mutex::new(Seen::default()));
        let recording = Recording(seen.clone());
        let address = crate::bench::serve_on_loopback(1, move || recording.clone()).remove(0);
        let genomes: Vec<Genome> = (0..100)
            .map(|i| {
                Genome::random(
                    ControllerKind::ALL[i as usize % 4],
                    &Default::default(),
                    &mut Rng::new(1, RngStream::Initial { individual: i }),
                )
            })
            .collect();
        let wires: Vec<WireGenome> = genomes.iter().map(WireGenome::of).collect();
        let settings = EvalSettings::default();
        let jobs = |indices: &[usize]| -> Vec<Job<'_>> {
            indices
                .iter()
                .map(|&index| Job {
                    id: index as u64,
                    index,
                    genome: &wires[index],
                    modules: genomes[index].module_count(),
                    settings: &settings,
                })
                .collect()
        };
        let indices = |answers: Vec<(u64, Evaluation)>| -> Vec<u64> {
            let mut i: Vec<u64> = answers.into_iter().map(|(i, _)| i).collect();
            i.sort_unstable();
            i
        };
        let runtime = tokio::runtime::Runtime::new().unwrap();
        runtime.block_on(async {
            let (link, threads) = dial(&address, None).await.unwrap();
            assert_eq!(threads, 4);
            let (mut a, mut b) = (link.clone(), link.clone());
            let (mut first, mut second) = tokio::join!(a.open(), b.open());
            let (first, second) = (first.as_mut().unwrap(), second.as_mut().unwrap());
            first.send(&jobs(&[0, 2, 4])).unwrap();
            second.send(&jobs(&[2, 6, 7])).unwrap();
            // Results may come over several replies.
            async fn receive(session: &mut GrpcSession, n: usize) -> Vec<(u64, Evaluation)> {
                let mut got = Vec::new();
                while got.len() < n {
                    got.extend(session.receive().await.unwrap());
                }
                got
            }
            let got = receive(first, 3).await;
            assert_eq!(indices(got), [0, 2, 4], "the first session's results only");
            let got = receive(second, 2).await;
            assert_eq!(indices(got), [2, 6], "the second session's; 7 is held");
            assert_eq!(seen.lock().unwrap().calls, 1, "one call for both sessions");

            // Dropping the second session cancels its job 7, which the worker still holds: the
            // cancellation goes out before the third session's job, so the worker has seen it
            // once that job is answered.
            let second_id = match &second.way {
                Way::Stream { id, .. } => *id,
                Way::Calls { .. } => panic!("a per-job session"),
            };
            let mut third = link.clone().open().await.unwrap();
            drop(std::mem::replace(
                second,
                link.clone().open().await.unwrap(),
            ));
            third.send(&jobs(&[8])).unwrap();
            assert_eq!(indices(third.receive().await.unwrap()), [8]);
            assert_eq!(
                seen.lock().unwrap().cancelled,
                [format!("{second_id}.7")],
                "the abandoned job is cancelled, and only it"
            );
            assert_eq!(seen.lock().unwrap().calls, 1, "still one call");

            // The worker ends the call: every session on it is lost, and the next session
            // opens a new call, on which it gets its results.
            third.send(&jobs(&[99])).unwrap();
            assert_eq!(third.receive().await.unwrap_err(), Lost::Closed);
            assert_eq!(first.receive().await.unwrap_err(), Lost::Closed);
            let mut fourth = link.clone().open().await.unwrap();
            fourth.send(&jobs(&[10])).unwrap();
            assert_eq!(indices(fourth.receive().await.unwrap()), [10]);
            assert_eq!(
                seen.lock().unwrap().calls,
                2,
                "a new call after the first ended"
            );
        });
    }
}
