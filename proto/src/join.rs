//! Joining a running master (`modbots-worker serve --master ADDR`): register the address the
//! master can dial, then heartbeat. A master that forgets the worker (it was dropped for missed
//! heartbeats, or the master restarted) answers NOT_FOUND, and the worker registers again; an
//! unreachable master is retried with backoff. Only a refusal of the worker itself (a different
//! model version, a wrong token) ends the worker, with the master's message.
//!
//! It lives here, beside the messages, because anything that serves `Evaluator` joins the same
//! way: the real worker, and the simulated workers of `modbots bench-cluster`.

use crate::auth::{PresentToken, Token};
use crate::pb;
use crate::pb::workers_client::WorkersClient;
use modbots_common::ModelVersion;
use std::time::Duration;

/// Registers with `master` as `advertise` and heartbeats until refused; returns why.
pub async fn join(
    master: String,
    advertise: String,
    threads: usize,
    token: Option<Token>,
) -> String {
    let uri = crate::uri(&master);
    let mut backoff = Duration::from_millis(200);
    loop {
        let session = async {
            let channel = tonic::transport::Endpoint::from_shared(uri.clone())
                .map_err(|e| Err(format!("bad master address {master:?}: {e}")))?
                .connect_timeout(Duration::from_secs(10))
                .connect()
                .await
                .map_err(|e| Ok(format!("cannot reach the master {master}: {e}")))?;
            let mut client =
                WorkersClient::with_interceptor(channel, PresentToken::new(token.as_ref()));
            let reply = client
                .register(pb::RegisterRequest {
                    address: advertise.clone(),
                    threads: threads as u32,
                    engine_fingerprint: ModelVersion::CURRENT.identity(),
                    version: env!("CARGO_PKG_VERSION").to_string(),
                })
                .await
                .map_err(|s| match s.code() {
                    tonic::Code::FailedPrecondition
                    | tonic::Code::Unauthenticated
                    | tonic::Code::InvalidArgument => Err(format!(
                        "the master {master} refused this worker: {}",
                        s.message()
                    )),
                    _ => Ok(format!("registering with {master} failed: {s}")),
                })?
                .into_inner();
            tracing::info!(
                "joined {master} as worker {} ({advertise})",
                reply.worker_id
            );
            let every = Duration::from_millis(u64::from(reply.heartbeat_interval_ms.max(100)));
            loop {
                tokio::time::sleep(every).await;
                if let Err(s) = client
                    .heartbeat(pb::HeartbeatRequest {
                        worker_id: reply.worker_id,
                    })
                    .await
                {
                    return Err::<(), _>(Ok(format!(
                        "heartbeat to {master}: {s}; registering again"
                    )));
                }
            }
        };
        match session.await {
            Err(Err(refused)) => return refused,
            Err(Ok(why)) => tracing::warn!("{why}"),
            Ok(()) => {}
        }
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(Duration::from_secs(10));
    }
}

/// The address to advertise for a worker bound to `bound`: `advertise` if given; else the
/// bound address, with an unspecified IP (0.0.0.0, ::) replaced by this host's name, which is
/// what other nodes of a cluster resolve.
pub fn advertised(bound: std::net::SocketAddr, advertise: Option<&str>) -> String {
    if let Some(a) = advertise {
        return a.to_string();
    }
    if bound.ip().is_unspecified() {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .ok()
            .filter(|h| !h.is_empty())
            .or_else(|| std::env::var("HOSTNAME").ok())
            .unwrap_or_else(|| "localhost".to_string());
        return format!("{host}:{}", bound.port());
    }
    bound.to_string()
}
