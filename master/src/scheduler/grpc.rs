//! The gRPC link to a worker's `Evaluator` service: the scheduler's transport. Protobuf stops
//! here: jobs go out through `modbots_proto::job_to_proto`, results come back through
//! `modbots_proto::evaluation_from_proto`, which checks them against the genome.

use super::link::{Job, Link, Lost};
use anyhow::{Context, bail};
use modbots_common::{Evaluation, ModelVersion, model};
use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_proto::{evaluation_from_proto, job_to_proto};
use std::time::Duration;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

/// The gRPC client to a worker, presenting the master's token.
#[derive(Clone)]
pub struct GrpcLink(EvaluatorClient<InterceptedService<Channel, PresentToken>>);

impl Link for GrpcLink {
    async fn call(&mut self, job: Job<'_>) -> Result<Evaluation, Lost> {
        let id = job.index.to_string();
        let message = job_to_proto(id.clone(), job.genome, job.settings);
        let reply = async {
            let mut stream = self
                .0
                .evaluate(pb::EvaluateRequest {
                    jobs: vec![message],
                })
                .await?
                .into_inner();
            stream.message().await
        };
        match reply.await {
            Ok(Some(r)) if r.job_id == id => evaluation_from_proto(&r, job.genome.module_count())
                .map_err(|e| Lost::Malformed(format!("sent a malformed result ({e})"))),
            Ok(Some(r)) => Err(Lost::Malformed(format!(
                "answered job {id} with job {}",
                r.job_id
            ))),
            Ok(None) => Err(Lost::Closed),
            Err(status) => Err(Lost::Failed(status.to_string())),
        }
    }
}

/// Connects to `address` presenting `token`, and checks that the worker runs this build's
/// model version. Returns the link and the worker's thread count.
pub async fn dial(address: &str, token: Option<&Token>) -> anyhow::Result<(GrpcLink, usize)> {
    let channel = Endpoint::from_shared(modbots_proto::uri(address))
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
    let ours = ModelVersion::CURRENT;
    if !ours.accepts(&info.engine_fingerprint) {
        bail!(
            "worker {address} runs {}, this master {ours}: its results would differ, so it is refused (use the same model version for master and workers)",
            model::describe(&info.engine_fingerprint)
        );
    }
    Ok((GrpcLink(client), info.threads.max(1) as usize))
}
