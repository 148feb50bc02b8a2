//! The `Evaluator` gRPC service: stateless, up to `threads` episodes at once.
//!
//! A request's jobs are all validated before any runs (a bad job rejects the request with
//! `INVALID_ARGUMENT` naming the field; the worker keeps serving). Each job then waits for one
//! of the `threads` permits shared by all requests and runs on a blocking thread; results
//! stream back as they finish. If the client goes away, jobs not yet started are skipped.

use crate::episode::evaluate;
use crate::model::engine_fingerprint;
use crate::wire::{job_from_proto, result_to_proto};
use modbots_proto::pb;
use modbots_proto::pb::evaluator_server::{Evaluator, EvaluatorServer};
use std::sync::Arc;
use std::time::Instant;
use tokio::sync::{Semaphore, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

/// The service state.
#[derive(Clone)]
pub struct EvaluatorService {
    threads: usize,
    permits: Arc<Semaphore>,
}

impl EvaluatorService {
    /// A service running at most `threads` episodes at once.
    pub fn new(threads: usize) -> Self {
        let threads = threads.max(1);
        EvaluatorService {
            threads,
            permits: Arc::new(Semaphore::new(threads)),
        }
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
    type EvaluateStream = ReceiverStream<Result<pb::EvalResult, Status>>;

    async fn evaluate(
        &self,
        request: Request<pb::EvaluateRequest>,
    ) -> Result<Response<Self::EvaluateStream>, Status> {
        let jobs = request
            .into_inner()
            .jobs
            .iter()
            .enumerate()
            .map(|(i, j)| job_from_proto(i, j))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        let (tx, rx) = mpsc::channel(jobs.len().max(1));
        for job in jobs {
            let (tx, permits) = (tx.clone(), self.permits.clone());
            tokio::spawn(async move {
                let Ok(_permit) = permits.acquire_owned().await else {
                    return;
                };
                if tx.is_closed() {
                    return; // the client is gone: do not start the episode
                }
                let started = Instant::now();
                let outcome = tokio::task::spawn_blocking(move || {
                    let r = evaluate(&job.genome, &job.settings);
                    (job.id, r)
                })
                .await;
                let message = match outcome {
                    Ok((id, r)) => Ok(result_to_proto(
                        &id,
                        &r,
                        started.elapsed().as_secs_f64() * 1000.0,
                    )),
                    Err(e) => Err(Status::internal(format!("evaluation task failed: {e}"))),
                };
                let _ = tx.send(message).await;
            });
        }
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn info(
        &self,
        _: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        Ok(Response::new(pb::InfoResponse {
            version: env!("CARGO_PKG_VERSION").into(),
            threads: self.threads as u32,
            engine_fingerprint: engine_fingerprint(),
        }))
    }
}

/// Serves on `listener` until SIGTERM or SIGINT, then stops accepting, lets in-flight
/// requests finish, and returns.
pub async fn serve(
    listener: tokio::net::TcpListener,
    threads: usize,
) -> Result<(), tonic::transport::Error> {
    use tokio_stream::StreamExt;
    // Small request/response messages: without TCP_NODELAY, Nagle's algorithm and delayed ACKs
    // add tens of milliseconds to every call.
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener).map(|s| {
        s.inspect(|stream| {
            let _ = stream.set_nodelay(true);
        })
    });
    tonic::transport::Server::builder()
        .add_service(EvaluatorService::new(threads).server())
        .serve_with_incoming_shutdown(incoming, shutdown_signal())
        .await
}

async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).expect("SIGTERM handler");
    tokio::select! {
        _ = term.recv() => {}
        _ = tokio::signal::ctrl_c() => {}
    }
    eprintln!("modbots-worker: shutting down: finishing in-flight evaluations");
}
