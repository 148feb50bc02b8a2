//! The `Experiments` gRPC service over [`Service`], and the server around it ([`run`]): token
//! check on every call (the health service exempt unless asked), a request size limit, health
//! and reflection, and a graceful shutdown when the caller's shutdown future completes.

use super::convert::{generation_to_proto, individual_to_proto, status_to_proto};
use super::{MAX_SPEC_BYTES, Refusal, Service, State};
use crate::scheduler::WorkerPool;
use modbots_proto::auth::{RequireToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::experiments_server::{Experiments, ExperimentsServer};
use std::pin::Pin;
use std::sync::Arc;
use tonic::service::interceptor::InterceptedService;
use tonic::{Request, Response, Status};

impl From<Refusal> for Status {
    fn from(r: Refusal) -> Status {
        match r {
            Refusal::Invalid(m) => Status::invalid_argument(m),
            Refusal::NotFound(m) => Status::not_found(m),
            Refusal::Conflict(m) => Status::already_exists(m),
            Refusal::NotNow(m) => Status::failed_precondition(m),
            Refusal::Internal(e) => {
                tracing::error!("internal error: {e:#}");
                Status::internal(format!("{e:#}"))
            }
        }
    }
}

struct Api(Arc<Service>);

type WatchStream = Pin<Box<dyn tokio_stream::Stream<Item = Result<pb::WatchEvent, Status>> + Send>>;

#[tonic::async_trait]
impl Experiments for Api {
    async fn submit(
        &self,
        request: Request<pb::SubmitRequest>,
    ) -> Result<Response<pb::SubmitResponse>, Status> {
        let r = request.into_inner();
        let service = self.0.clone();
        // Creating the store and the thread touches the disk: off the async threads.
        let (id, created) = tokio::task::spawn_blocking(move || {
            service.submit(&r.request_id, &r.name, &r.config_toml, r.weight)
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))??;
        Ok(Response::new(pb::SubmitResponse { id, created }))
    }

    async fn list(
        &self,
        _: Request<pb::ListRequest>,
    ) -> Result<Response<pb::ListResponse>, Status> {
        Ok(Response::new(pb::ListResponse {
            experiments: self.0.list().iter().map(status_to_proto).collect(),
        }))
    }

    async fn get(
        &self,
        request: Request<pb::GetRequest>,
    ) -> Result<Response<pb::ExperimentStatus>, Status> {
        Ok(Response::new(status_to_proto(
            &self.0.get(&request.into_inner().id)?,
        )))
    }

    type WatchStream = WatchStream;

    async fn watch(
        &self,
        request: Request<pb::WatchRequest>,
    ) -> Result<Response<Self::WatchStream>, Status> {
        let r = request.into_inner();
        let experiment = self.0.experiment(&r.id)?;
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        tokio::spawn(async move {
            let mut changes = experiment.subscribe();
            let mut next = r.from_generation;
            let mut reported: Option<State> = None;
            loop {
                changes.borrow_and_update();
                let (generations, status) = {
                    let live = experiment.live.lock().expect("experiment lock");
                    let generations: Vec<pb::GenerationStats> = live
                        .history
                        .iter()
                        .filter(|g| g.generation >= next)
                        .map(generation_to_proto)
                        .collect();
                    (generations, live.state)
                };
                use pb::watch_event::Event;
                let send = |event: Event| {
                    let tx = tx.clone();
                    async move {
                        tx.send(Ok(pb::WatchEvent { event: Some(event) }))
                            .await
                            .is_ok()
                    }
                };
                // The status first, then the new generations, then the status if it changed.
                if reported.is_none() {
                    if !send(Event::Status(status_to_proto(&experiment.status()))).await {
                        return;
                    }
                    reported = Some(status);
                }
                for g in generations {
                    next = g.generation + 1;
                    if !send(Event::Generation(g)).await {
                        return;
                    }
                }
                if reported != Some(status) {
                    if !send(Event::Status(status_to_proto(&experiment.status()))).await {
                        return;
                    }
                    reported = Some(status);
                }
                if status.is_final() || changes.changed().await.is_err() {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn cancel(
        &self,
        request: Request<pb::CancelRequest>,
    ) -> Result<Response<pb::ExperimentStatus>, Status> {
        Ok(Response::new(status_to_proto(
            &self.0.cancel(&request.into_inner().id)?,
        )))
    }

    async fn results(
        &self,
        request: Request<pb::ResultsRequest>,
    ) -> Result<Response<pb::ResultsResponse>, Status> {
        let r = request.into_inner();
        let experiment = self.0.experiment(&r.id)?;
        let history = experiment
            .live
            .lock()
            .expect("experiment lock")
            .history
            .clone();
        if r.individual.is_none() && !r.best_genome {
            if r.generation.is_some() {
                return Err(Status::invalid_argument(
                    "generation needs individual or best_genome",
                ));
            }
            return Ok(Response::new(pb::ResultsResponse {
                generations: history.iter().map(generation_to_proto).collect(),
                individual: None,
            }));
        }
        let row = experiment
            .read(r.generation, r.individual.map(|i| i as usize))
            .await?;
        Ok(Response::new(pb::ResultsResponse {
            generations: Vec::new(),
            individual: Some(individual_to_proto(&row)),
        }))
    }
}

/// Who may call the service and where it keeps its data.
pub struct ServeOptions {
    /// The data directory: the experiment table and every experiment's run store.
    pub data: std::path::PathBuf,
    /// The secret every call must present, also presented to the workers.
    pub token: Option<Token>,
    /// Whether the health service requires the token too (by default probes need none).
    pub protect_health: bool,
    /// At most this many experiments run at once; the others wait, queued, in submission
    /// order (None: no limit).
    pub max_running: Option<usize>,
    /// The dashboard, if it is served (`--http`).
    pub http: Option<super::HttpOptions>,
}

/// Serves the `Experiments` and `Workers` services on `listener`, with every experiment of the
/// data directory running on `pool`, until `shutdown` completes; then pauses every experiment
/// (the next `serve` resumes them), waits for their threads and returns. The caller owns the
/// signals: the binary turns SIGTERM, SIGINT and SIGUSR1 into `shutdown`, a test completes it
/// directly.
pub async fn run(
    listener: tokio::net::TcpListener,
    options: ServeOptions,
    pool: WorkerPool,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let local = listener.local_addr()?;
    modbots_proto::auth::check_exposure(local, options.token.as_ref())
        .map_err(anyhow::Error::msg)?;
    if let Some(http) = &options.http {
        modbots_proto::auth::check_exposure(http.listener.local_addr()?, options.token.as_ref())
            .map_err(|e| anyhow::anyhow!("the dashboard (--http): {e}"))?;
    }
    let data = options.data.clone();
    let max_running = options.max_running;
    let service =
        tokio::task::spawn_blocking(move || Service::start(&data, Arc::new(pool), max_running))
            .await??;
    // Tests and scripts read the address from here (the port may have been 0).
    tracing::info!(
        "serving experiments on {local}, data in {}",
        options.data.display()
    );
    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<ExperimentsServer<Api>>().await;
    let guard = RequireToken(options.token.clone());
    let health_guard = RequireToken(options.token.clone().filter(|_| options.protect_health));
    let api =
        ExperimentsServer::new(Api(service.clone())).max_decoding_message_size(4 * MAX_SPEC_BYTES);
    let membership = super::workers::Membership::new(service.pool(), options.token.clone());
    // The reaper outlives the experiments: a worker that falls silent while they wind down is
    // still dropped (and its jobs requeued) in seconds, not at the job timeout.
    let reaping = crate::stop::Stop::new();
    let reaper = tokio::spawn(membership.clone().reap(reaping.clone()));
    let dashboard_stop = crate::stop::Stop::new();
    let dashboard = match options.http {
        Some(http) => {
            let router = super::http::router(
                service.clone(),
                membership.clone(),
                super::http::Hosts::new(&http.hosts),
                options.token.clone(),
                dashboard_stop.clone(),
            );
            Some(tokio::spawn(super::http::serve(
                http.listener,
                router,
                dashboard_stop.clone(),
            )))
        }
        None => None,
    };
    let workers = pb::workers_server::WorkersServer::new(super::workers::WorkersApi(membership))
        .max_decoding_message_size(64 * 1024);
    let (stop_serving, stopped) = tokio::sync::oneshot::channel::<()>();
    let mut server = tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(InterceptedService::new(health_service, health_guard))
            .add_service(InterceptedService::new(api, guard.clone()))
            .add_service(InterceptedService::new(workers, guard.clone()))
            .add_service(InterceptedService::new(
                modbots_proto::reflection().build_v1()?,
                guard.clone(),
            ))
            .add_service(InterceptedService::new(
                modbots_proto::reflection().build_v1alpha()?,
                guard,
            ))
            .serve_with_incoming_shutdown(
                tokio_stream::wrappers::TcpListenerStream::new(listener),
                async {
                    let _ = stopped.await;
                },
            ),
    );
    let served = tokio::select! {
        ended = &mut server => Some(ended),
        () = shutdown => None,
        () = service.failed() => None,
    };
    // No new generation starts from here on, whatever the connections do.
    service.pause_all();
    let result = match served {
        Some(ended) => ended.map_err(anyhow::Error::from).and_then(|r| Ok(r?)),
        None => {
            let _ = stop_serving.send(());
            // Open Watch streams and idle clients keep connections alive; give them a moment
            // to finish, then stop regardless: no request is served after this.
            if tokio::time::timeout(std::time::Duration::from_secs(5), &mut server)
                .await
                .is_err()
            {
                server.abort();
            }
            Ok(())
        }
    };
    dashboard_stop.request();
    if let Some(dashboard) = dashboard {
        match dashboard.await {
            Ok(Err(e)) => tracing::error!("the dashboard stopped with an error: {e:#}"),
            Err(e) => tracing::error!("the dashboard panicked: {e}"),
            Ok(Ok(())) => {}
        }
    }
    tracing::info!("stopping; experiments in progress resume on the next `modbots serve`");
    let stopping = service.clone();
    tokio::task::spawn_blocking(move || stopping.shut_down()).await?;
    reaping.request();
    let _ = reaper.await;
    match service.take_fatal() {
        Some(fatal) => Err(fatal),
        None => result,
    }
}
