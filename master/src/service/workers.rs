//! Workers joining the service (`modbots-worker serve --master ADDR`): the membership of the
//! shared pool. The `Workers` gRPC service registers workers into the pool and records their
//! heartbeats, and the reaper drops a worker silent for three heartbeat intervals. Dropping a
//! worker puts its jobs in flight back in the queue at once, so the experiments' results do not
//! change.

use crate::scheduler::WorkerPool;
use crate::stop::Stop;
use modbots_common::{ModelVersion, model};
use modbots_proto::auth::Token;
use modbots_proto::pb;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tonic::{Request, Response, Status};

/// How often workers heartbeat.
pub(crate) const HEARTBEAT: Duration = Duration::from_millis(1000);
/// Heartbeats a worker may miss before it is dropped.
const MISSES: u32 = 3;

/// The joined workers: pool id → (address, last heartbeat).
pub(crate) struct Membership {
    pool: Arc<WorkerPool>,
    /// Presented to the workers when the master dials them.
    token: Option<Token>,
    seen: Mutex<HashMap<u64, (String, Instant)>>,
}

impl Membership {
    pub(crate) fn new(pool: Arc<WorkerPool>, token: Option<Token>) -> Arc<Membership> {
        Arc::new(Membership {
            pool,
            token,
            seen: Mutex::new(HashMap::new()),
        })
    }

    /// Drops the workers that missed their heartbeats, once per heartbeat interval, until
    /// `stop`.
    pub(crate) async fn reap(self: Arc<Self>, stop: Stop) {
        let mut every = tokio::time::interval(HEARTBEAT);
        every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = every.tick() => {}
                () = stop.stopped() => return,
            }
            let silent: Vec<(u64, String)> = {
                let seen = self.seen.lock().expect("membership lock");
                seen.iter()
                    .filter(|(_, (_, at))| at.elapsed() > HEARTBEAT * MISSES)
                    .map(|(id, (address, _))| (*id, address.clone()))
                    .collect()
            };
            for (id, address) in silent {
                self.seen.lock().expect("membership lock").remove(&id);
                self.pool.remove_worker(id);
                tracing::warn!("worker {address} stopped heartbeating; dropped, its jobs requeued");
            }
        }
    }
}

impl Membership {
    /// How long ago each joined worker last heartbeated, by pool id (workers the service was
    /// started with do not heartbeat and are not here).
    pub(crate) fn heartbeats(&self) -> HashMap<u64, Duration> {
        self.seen
            .lock()
            .expect("membership lock")
            .iter()
            .map(|(id, (_, at))| (*id, at.elapsed()))
            .collect()
    }
}

/// The gRPC face of a [`Membership`].
pub(crate) struct WorkersApi(pub(crate) Arc<Membership>);

#[tonic::async_trait]
impl pb::workers_server::Workers for WorkersApi {
    async fn register(
        &self,
        request: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        let r = request.into_inner();
        let ours = ModelVersion::CURRENT;
        if !ours.accepts(&r.engine_fingerprint) {
            return Err(Status::failed_precondition(format!(
                "this master runs {ours} but the worker runs {}: its results would differ, so it is refused (use the same model version for master and workers)",
                model::describe(&r.engine_fingerprint)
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
        let members = &self.0;
        let address = r.address.clone();
        // The same worker registering again (after a drop, or a master restart) replaces its
        // old entry.
        let stale: Vec<u64> = members
            .seen
            .lock()
            .expect("membership lock")
            .iter()
            .filter(|(_, (a, _))| *a == address)
            .map(|(id, _)| *id)
            .collect();
        for id in stale {
            members.seen.lock().expect("membership lock").remove(&id);
            members.pool.remove_worker(id);
        }
        let id = members
            .pool
            .add_worker(&address, members.token.as_ref())
            .await
            .map_err(|e| {
                Status::unavailable(format!("cannot use the worker at {}: {e:#}", r.address))
            })?;
        members
            .seen
            .lock()
            .expect("membership lock")
            .insert(id, (address, Instant::now()));
        tracing::info!(
            "worker {} joined ({} threads); {} threads in the pool",
            r.address,
            r.threads,
            members.pool.threads()
        );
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
        match self.0.seen.lock().expect("membership lock").get_mut(&id) {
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
