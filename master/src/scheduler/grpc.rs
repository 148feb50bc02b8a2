//! The gRPC link to a worker's `Evaluator` service: the scheduler's transport. Protobuf stops
//! here: jobs go out through `modbots_proto::job_to_proto`, results come back through
//! `modbots_proto::evaluation_from_proto`, which checks them against the genome.
//!
//! A session is one `EvaluateStream` call ([`Dispatch::Batched`]): the jobs the pool hands over
//! at once go out as one message, and the worker replies with whatever results are ready
//! together. [`Dispatch::PerJob`], one `Evaluate` call per job, is how the scheduler worked
//! before; `modbots bench-scheduler` measures it beside the batched one, and a worker that does
//! not serve `EvaluateStream` is spoken to that way.

use super::link::{Job, Link, Lost, Session};
use anyhow::{Context, bail};
use modbots_common::{Evaluation, ModelVersion, model};
use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_proto::{evaluation_from_proto, job_to_proto};
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::task::JoinSet;
use tokio_stream::wrappers::UnboundedReceiverStream;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

type Client = EvaluatorClient<InterceptedService<Channel, PresentToken>>;

/// The most jobs in one message: far under the worker's 256 MiB message limit even for large
/// centralized genomes (a random initial one is about 18 KB on the wire).
const MAX_JOBS_PER_MESSAGE: usize = 64;

/// How jobs travel to a worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dispatch {
    /// One `EvaluateStream` call per batch and worker, several jobs per message.
    Batched,
    /// One `Evaluate` call per job.
    PerJob,
}

/// The gRPC client to a worker, presenting the master's token.
#[derive(Clone)]
pub struct GrpcLink {
    client: Client,
    dispatch: Dispatch,
    /// Set when the worker answered `EvaluateStream` with `UNIMPLEMENTED` (a build from before
    /// batched dispatch): from then on it gets one call per job.
    per_job_only: Arc<AtomicBool>,
}

impl GrpcLink {
    /// The same worker, spoken to with `dispatch`.
    pub fn dispatching(self, dispatch: Dispatch) -> GrpcLink {
        GrpcLink { dispatch, ..self }
    }
}

impl Link for GrpcLink {
    type Session = GrpcSession;

    async fn open(&mut self) -> Result<GrpcSession, Lost> {
        let per_job = || Way::Calls {
            client: self.client.clone(),
            calls: JoinSet::new(),
        };
        let way = if self.dispatch == Dispatch::PerJob || self.per_job_only.load(Ordering::Relaxed)
        {
            per_job()
        } else {
            let (jobs, outgoing) = mpsc::unbounded_channel();
            match self
                .client
                .clone()
                .evaluate_stream(UnboundedReceiverStream::new(outgoing))
                .await
            {
                Ok(replies) => Way::Stream {
                    jobs,
                    replies: replies.into_inner(),
                },
                Err(status) if status.code() == tonic::Code::Unimplemented => {
                    tracing::info!(
                        "a worker does not serve EvaluateStream; it gets one call per job ({})",
                        status.message()
                    );
                    self.per_job_only.store(true, Ordering::Relaxed);
                    per_job()
                }
                Err(status) => return Err(Lost::Failed(status.to_string())),
            }
        };
        Ok(GrpcSession {
            outstanding: HashMap::new(),
            way,
        })
    }
}

/// One batch's jobs on one worker.
pub struct GrpcSession {
    /// Jobs sent and not answered: their index and module count, which results are checked
    /// against.
    outstanding: HashMap<usize, usize>,
    way: Way,
}

enum Way {
    /// One `EvaluateStream` call.
    Stream {
        jobs: mpsc::UnboundedSender<pb::EvaluateRequest>,
        replies: tonic::Streaming<pb::EvaluateReply>,
    },
    /// One `Evaluate` call per job, each a task; dropping the set cancels them.
    Calls {
        client: Client,
        calls: JoinSet<Result<pb::EvalResult, Lost>>,
    },
}

impl GrpcSession {
    /// Checks one result against the job it names, which must be in flight on this session.
    fn accept(&mut self, r: &pb::EvalResult) -> Result<(usize, Evaluation), Lost> {
        let modules = r
            .job_id
            .parse::<usize>()
            .ok()
            .and_then(|i| self.outstanding.remove(&i).map(|m| (i, m)));
        let Some((index, modules)) = modules else {
            return Err(Lost::Malformed(format!(
                "answered job {:?}, which it does not hold",
                r.job_id
            )));
        };
        evaluation_from_proto(r, modules)
            .map(|e| (index, e))
            .map_err(|e| Lost::Malformed(format!("sent a malformed result ({e})")))
    }
}

impl Session for GrpcSession {
    fn packs_jobs(&self) -> bool {
        matches!(self.way, Way::Stream { .. })
    }

    fn send(&mut self, jobs: &[Job<'_>]) -> Result<(), Lost> {
        for job in jobs {
            self.outstanding
                .insert(job.index, job.genome.module_count());
        }
        let message = |j: &Job<'_>| job_to_proto(j.index.to_string(), j.genome, j.settings);
        match &mut self.way {
            Way::Stream { jobs: out, .. } => {
                for chunk in jobs.chunks(MAX_JOBS_PER_MESSAGE) {
                    out.send(pb::EvaluateRequest {
                        jobs: chunk.iter().map(message).collect(),
                    })
                    .map_err(|_| Lost::Closed)?;
                }
                Ok(())
            }
            Way::Calls { client, calls } => {
                for job in jobs {
                    let message = message(job);
                    let mut client = client.clone();
                    calls.spawn(async move {
                        let id = message.job_id.clone();
                        let mut results = client
                            .evaluate(pb::EvaluateRequest {
                                jobs: vec![message],
                            })
                            .await
                            .map_err(|s| Lost::Failed(s.to_string()))?
                            .into_inner();
                        match results.message().await {
                            Ok(Some(r)) if r.job_id == id => Ok(r),
                            Ok(Some(r)) => Err(Lost::Malformed(format!(
                                "answered job {id} with job {}",
                                r.job_id
                            ))),
                            Ok(None) => Err(Lost::Closed),
                            Err(status) => Err(Lost::Failed(status.to_string())),
                        }
                    });
                }
                Ok(())
            }
        }
    }

    async fn receive(&mut self) -> Result<Vec<(usize, Evaluation)>, Lost> {
        loop {
            let results = match &mut self.way {
                Way::Stream { replies, .. } => match replies.message().await {
                    Ok(Some(reply)) => reply.results,
                    Ok(None) => return Err(Lost::Closed),
                    Err(status) => return Err(Lost::Failed(status.to_string())),
                },
                Way::Calls { calls, .. } => match calls.join_next().await {
                    Some(Ok(result)) => vec![result?],
                    Some(Err(panic)) => return Err(Lost::Failed(panic.to_string())),
                    // Nothing in flight: nothing will arrive.
                    None => std::future::pending().await,
                },
            };
            if !results.is_empty() {
                return results.iter().map(|r| self.accept(r)).collect();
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
        client,
        dispatch: Dispatch::Batched,
        per_job_only: Arc::new(AtomicBool::new(false)),
    };
    Ok((link, info.threads.max(1) as usize))
}
