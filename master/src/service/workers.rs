//! Workers joining the service (`modbots-worker serve --master ADDR`): the `Workers` gRPC
//! service that registers them into the shared pool and keeps track of their heartbeats, and
//! the reaper that drops a worker silent for three heartbeat intervals. Dropping a worker puts
//! its jobs in flight back in the queue at once, so the experiments' results do not change.

use crate::remote::RemotePool;
use modbots_proto::auth::Token;
use modbots_proto::pb;
use modbots_worker::model::engine_fingerprint;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tonic::{Request, Response, Status};

/// How often workers heartbeat.
pub(crate) const HEARTBEAT: Duration = Duration::from_millis(1000);
/// Heartbeats a worker may miss before it is dropped.
const MISSES: u32 = 3;

/// Registered workers: id → (address, last heartbeat).
pub(crate) struct Registrar {
    pool: Arc<RemotePool>,
    /// Presented to the workers when the master dials them.
    token: Option<Token>,
    seen: Mutex<HashMap<u64, (String, Instant)>>,
}

impl Registrar {
    pub(crate) fn new(pool: Arc<RemotePool>, token: Option<Token>) -> Arc<Registrar> {
        Arc::new(Registrar {
            pool,
            token,
            seen: Mutex::new(HashMap::new()),
        })
    }

    /// Drops the workers that missed their heartbeats; runs until the process ends.
    pub(crate) async fn reap(self: Arc<Self>) {
        loop {
            tokio::time::sleep(HEARTBEAT).await;
            let silent: Vec<(u64, String)> = {
                let seen = self.seen.lock().expect("registrar lock");
                seen.iter()
                    .filter(|(_, (_, at))| at.elapsed() > HEARTBEAT * MISSES)
                    .map(|(id, (address, _))| (*id, address.clone()))
                    .collect()
            };
            for (id, address) in silent {
                self.seen.lock().expect("registrar lock").remove(&id);
                self.pool.remove_worker(id);
                eprintln!(
                    "modbots: worker {address} stopped heartbeating; dropped, its jobs requeued"
                );
                tracing::warn!(%address, id, "worker dropped: no heartbeat");
            }
        }
    }
}

/// The gRPC face of a [`Registrar`].
pub(crate) struct WorkersApi(pub(crate) Arc<Registrar>);

#[tonic::async_trait]
impl pb::workers_server::Workers for WorkersApi {
    async fn register(
        &self,
        request: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        let r = request.into_inner();
        let expected = engine_fingerprint();
        if r.engine_fingerprint != expected {
            return Err(Status::failed_precondition(format!(
                "this master runs engine `{expected}` but the worker runs `{}`: its results would differ, so it is refused (use the same modbots build for master and workers)",
                r.engine_fingerprint
            )));
        }
        if r.address.is_empty()
            || r.address.len() > 256
            || r.address.chars().any(char::is_whitespace)
        {
            return Err(Status::invalid_argument(
                "address must be the host:port the master can dial (1 to 256 characters, no spaces)",
            ));
        }
        let registrar = self.0.clone();
        let address = r.address.clone();
        // The same worker registering again (after a drop, or a master restart) replaces its
        // old entry.
        let stale: Vec<u64> = registrar
            .seen
            .lock()
            .expect("registrar lock")
            .iter()
            .filter(|(_, (a, _))| *a == address)
            .map(|(id, _)| *id)
            .collect();
        let id = tokio::task::spawn_blocking(move || {
            for id in stale {
                registrar.seen.lock().expect("registrar lock").remove(&id);
                registrar.pool.remove_worker(id);
            }
            let id = registrar
                .pool
                .add_worker(&address, registrar.token.as_ref())?;
            registrar
                .seen
                .lock()
                .expect("registrar lock")
                .insert(id, (address, Instant::now()));
            Ok::<_, anyhow::Error>(id)
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))?
        .map_err(|e| {
            Status::unavailable(format!("cannot use the worker at {}: {e:#}", r.address))
        })?;
        eprintln!(
            "modbots: worker {} joined ({} threads); {} threads in the pool",
            r.address,
            r.threads,
            self.0.pool.threads()
        );
        tracing::info!(address = %r.address, threads = r.threads, id, "worker joined");
        Ok(Response::new(pb::RegisterResponse {
            worker_id: id,
            heartbeat_interval_ms: HEARTBEAT.as_millis() as u32,
        }))
    }

    async fn heartbeat(
        &self,
        request: Request<pb::HeartbeatRequest>,
    ) -> Result<Response<pb::HeartbeatResponse>, Status> {
        let id = request.into_inner().worker_id;
        match self.0.seen.lock().expect("registrar lock").get_mut(&id) {
            Some(entry) => {
                entry.1 = Instant::now();
                Ok(Response::new(pb::HeartbeatResponse {}))
            }
            None => Err(Status::not_found(format!(
                "worker {id} is not registered here; register again"
            ))),
        }
    }
}
