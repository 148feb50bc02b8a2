//! The `Evaluator` gRPC service: stateless, up to `threads` episodes at once.
//!
//! A request's jobs are all validated before any runs (a bad job rejects the request with
//! `INVALID_ARGUMENT` naming the field; the worker keeps serving). Valid jobs join one queue,
//! shared by all requests, that `threads` evaluation threads take from in order; results stream
//! back as they finish. If the client goes away, its jobs not yet started are skipped.
//!
//! `Evaluate` takes one message of jobs per call; `EvaluateStream` (batched dispatch, what the
//! master uses) takes any number of messages on one call, queues each message's jobs as it
//! arrives, and sends the results ready at each moment as one reply, so neither side pays a
//! call per job. The master keeps one such call open per worker, shared by all its
//! experiments, and names in a message's `cancel` the jobs it no longer wants: those not yet
//! started are skipped. A bad message ends that call with `INVALID_ARGUMENT`, and the call's
//! jobs not yet started are skipped. When the server shuts down, its open calls stop reading,
//! answer the jobs they queued and end, so that a graceful shutdown ends although the master
//! would keep the call open.
//!
//! The evaluation threads are plain threads that take their next job themselves: a thread that
//! finishes an episode starts the next queued one at once, without waiting for the async
//! runtime to be scheduled on a machine whose cores are busy with episodes.
//!
//! A job identical to one held (queued or running: the same genome and settings) joins it
//! instead of being queued again ([`held`]), so a worker never holds two copies of one job.

use crate::episode::evaluate;
use modbots_common::ModelVersion;
use modbots_proto::auth::{RequireToken, Token};
use modbots_proto::pb::evaluator_server::{Evaluator, EvaluatorServer};
use modbots_proto::{Job, Replies, evaluation_to_proto, job_from_proto, pb};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::sync::{mpsc, watch};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::UnboundedReceiverStream;
use tonic::service::interceptor::InterceptedService;
use tonic::{Request, Response, Status, Streaming};

mod held;

use held::{Call, Held, Key, Waiting};

/// One queued computation: its job (the first caller's; the callers waiting for it are in
/// [`Held`]) and its key.
struct Task {
    key: Key,
    job: Job,
}

/// The service state.
#[derive(Clone)]
pub struct EvaluatorService {
    threads: usize,
    queue: std::sync::mpsc::Sender<Task>,
    held: Arc<Held>,
    /// Becomes true (or its sender goes away) when the server shuts down.
    closing: watch::Receiver<bool>,
}

impl EvaluatorService {
    /// A service running at most `threads` episodes at once, on that many threads. Its
    /// `EvaluateStream` calls stop taking jobs once `closing` turns true or its sender is
    /// dropped. The threads end when the service (every clone of it) is dropped and the queue
    /// is empty.
    pub fn new(threads: usize, closing: watch::Receiver<bool>) -> Self {
        let threads = threads.max(1);
        let (queue, tasks) = std::sync::mpsc::channel::<Task>();
        let tasks = Arc::new(Mutex::new(tasks));
        let held = Arc::new(Held::default());
        for i in 0..threads {
            let (tasks, held) = (tasks.clone(), held.clone());
            std::thread::Builder::new()
                .name(format!("evaluate-{i}"))
                .spawn(move || evaluation_thread(&tasks, &held))
                .expect("cannot start an evaluation thread");
        }
        EvaluatorService {
            threads,
            queue,
            held,
            closing,
        }
    }

    /// Validates every job of `request`, then queues them in order for `call` (a job identical
    /// to one held joins it instead).
    fn enqueue(&self, request: &pb::EvaluateRequest, call: &Arc<Call>) -> Result<(), Status> {
        let jobs = request
            .jobs
            .iter()
            .enumerate()
            .map(|(i, j)| job_from_proto(i, j))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        for job in jobs {
            let key = held::key(&job.genome, &job.settings);
            let waiting = Waiting {
                job_id: job.id.clone(),
                call: call.clone(),
            };
            if !self.held.admit(&key, waiting) {
                tracing::debug!(job = %job.id, "joins the identical job this worker holds");
            } else if self.queue.send(Task { key, job }).is_err() {
                return Err(Status::unavailable("the evaluation threads have stopped"));
            }
        }
        Ok(())
    }

    /// The tonic server for this service, with message size limits for large batches.
    pub fn server(self) -> EvaluatorServer<Self> {
        EvaluatorServer::new(self)
            .max_decoding_message_size(256 << 20)
            .max_encoding_message_size(64 << 20)
    }
}

#[tonic::async_trait]
impl Evaluator for EvaluatorService {
    type EvaluateStream = UnboundedReceiverStream<Result<pb::EvalResult, Status>>;
    type EvaluateStreamStream = Replies;

    async fn evaluate(
        &self,
        request: Request<pb::EvaluateRequest>,
    ) -> Result<Response<Self::EvaluateStream>, Status> {
        let (tx, rx) = mpsc::unbounded_channel();
        self.enqueue(&request.into_inner(), &Call::new(tx))?;
        Ok(Response::new(UnboundedReceiverStream::new(rx)))
    }

    async fn evaluate_stream(
        &self,
        request: Request<Streaming<pb::EvaluateRequest>>,
    ) -> Result<Response<Self::EvaluateStreamStream>, Status> {
        let mut requests = request.into_inner();
        let (tx, replies) = Replies::channel();
        let service = self.clone();
        let mut closing = self.closing.clone();
        // Reads the client's messages until it half-closes or goes away, or the server shuts
        // down; the replies end once this task and every queued job of the call have dropped
        // their senders.
        tokio::spawn(async move {
            let call = Call::new(tx);
            loop {
                let message = tokio::select! {
                    message = requests.next() => message,
                    _ = closing.wait_for(|closing| *closing) => {
                        tracing::debug!("shutting down: a call takes no more jobs");
                        return;
                    }
                };
                let Some(message) = message else {
                    return;
                };
                let queued = message.and_then(|m| {
                    service.enqueue(&m, &call)?;
                    for id in &m.cancel {
                        if call.cancel(id) {
                            tracing::debug!(job = %id, "cancelled before it started");
                        }
                    }
                    Ok(())
                });
                if let Err(status) = queued {
                    let _ = call.results().send(Err(status));
                    return;
                }
            }
        });
        Ok(Response::new(replies))
    }

    async fn info(
        &self,
        _: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        Ok(Response::new(pb::InfoResponse {
            version: env!("CARGO_PKG_VERSION").into(),
            threads: self.threads as u32,
            engine_fingerprint: ModelVersion::CURRENT.identity(),
            wire_revision: modbots_proto::WIRE_REVISION,
        }))
    }
}

/// Takes queued jobs until the queue closes. `evaluate` turns a panic into a `failed` result,
/// so one bad genome never takes a thread down.
fn evaluation_thread(tasks: &Mutex<std::sync::mpsc::Receiver<Task>>, held: &Held) {
    loop {
        // Hold the lock only to take a task, never while evaluating.
        let next = tasks.lock().map(|t| t.recv());
        let Ok(Ok(Task { key, job })) = next else {
            return;
        };
        if !held.start(&key) {
            continue; // every caller is gone: do not start the episode
        }
        let started = Instant::now();
        let r = evaluate(&job.genome, &job.settings);
        let wall_ms = started.elapsed().as_secs_f64() * 1000.0;
        for Waiting { job_id, call } in held.finish(&key) {
            // A closed channel means that caller left, and its result is not needed.
            let _ = call
                .results()
                .send(Ok(evaluation_to_proto(&job_id, &r, wall_ms)));
        }
    }
}

/// Who may call a worker.
#[derive(Debug, Clone, Default)]
pub struct Access {
    /// The shared secret every call must present (none: every call passes, which
    /// [`modbots_proto::auth::check_exposure`] allows only on loopback).
    pub token: Option<Token>,
    /// Whether the health service requires the token too. By default it does not, so that
    /// probes (load balancers, Slurm scripts, grpc_health_probe) need no secret.
    pub protect_health: bool,
}

/// Serves on `listener` until `shutdown` completes, then stops accepting, lets in-flight
/// requests finish, and returns. Beside the `Evaluator` it serves the standard
/// `grpc.health.v1` health service and server reflection (`v1` and `v1alpha`). The caller owns
/// the signals (a binary turns SIGTERM into `shutdown`; a test just drops a sender).
pub async fn serve(
    listener: tokio::net::TcpListener,
    threads: usize,
    access: Access,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), ServeError> {
    modbots_proto::auth::check_exposure(listener.local_addr()?, access.token.as_ref())
        .map_err(ServeError::Exposed)?;
    use tokio_stream::StreamExt;
    // Small request/response messages: without TCP_NODELAY, Nagle's algorithm and delayed ACKs
    // add tens of milliseconds to every call.
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener).map(|s| {
        s.inspect(|stream| {
            let _ = stream.set_nodelay(true);
        })
    });
    let (health, health_service) = tonic_health::server::health_reporter();
    health
        .set_serving::<EvaluatorServer<EvaluatorService>>()
        .await;
    let guard = RequireToken(access.token.clone());
    let (close, closing) = watch::channel(false);
    let health_guard = RequireToken(access.token.clone().filter(|_| access.protect_health));
    modbots_proto::evaluator_server()
        .add_service(InterceptedService::new(health_service, health_guard))
        .add_service(InterceptedService::new(
            EvaluatorService::new(threads, closing).server(),
            guard.clone(),
        ))
        .add_service(InterceptedService::new(
            modbots_proto::reflection().build_v1()?,
            guard.clone(),
        ))
        .add_service(InterceptedService::new(
            modbots_proto::reflection().build_v1alpha()?,
            guard,
        ))
        .serve_with_incoming_shutdown(incoming, async move {
            shutdown.await;
            tracing::info!("shutting down: finishing in-flight evaluations");
            let _ = close.send(true);
        })
        .await?;
    Ok(())
}

/// Why a worker could not serve.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The address is reachable from other machines and no token was given.
    #[error("{0}")]
    Exposed(String),
    /// The listener's address could not be read.
    #[error("cannot read the listening address: {0}")]
    Address(#[from] std::io::Error),
    /// The reflection service could not be built from the descriptors.
    #[error("cannot build the reflection service: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// The server failed.
    #[error("server error: {0}")]
    Transport(#[from] tonic::transport::Error),
}
