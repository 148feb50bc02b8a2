//! The dashboard's JSON and event-stream endpoints, over the same [`Service`] calls as the gRPC
//! `Experiments` service, with the same validation and messages.

use super::Dashboard;
use crate::service::experiment::StatusView;
use crate::service::{Refusal, State as Phase};
use crate::store::{FitnessStats, GenerationRow};
use axum::Json;
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

/// A refusal as the API answers it: a status and `{"error": "..."}`.
#[derive(Debug)]
pub(crate) struct ApiError(pub(crate) StatusCode, pub(crate) String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        #[derive(Serialize)]
        struct Body {
            error: String,
        }
        (self.0, Json(Body { error: self.1 })).into_response()
    }
}

impl From<Refusal> for ApiError {
    fn from(r: Refusal) -> ApiError {
        match r {
            Refusal::Invalid(m) => ApiError(StatusCode::BAD_REQUEST, m),
            Refusal::NotFound(m) => ApiError(StatusCode::NOT_FOUND, m),
            Refusal::Conflict(m) | Refusal::NotNow(m) => ApiError(StatusCode::CONFLICT, m),
            Refusal::Internal(e) => {
                tracing::error!("internal error: {e:#}");
                ApiError(StatusCode::INTERNAL_SERVER_ERROR, format!("{e:#}"))
            }
        }
    }
}

/// An experiment as the list and its page show it.
#[derive(Debug, Serialize)]
pub(crate) struct ExperimentJson {
    id: String,
    name: String,
    request_id: String,
    controller: String,
    seed: u64,
    population: usize,
    state: &'static str,
    /// The last committed generation.
    generation: Option<u64>,
    /// Offspring generations it runs to.
    generations: u64,
    best_fitness: Option<f64>,
    evaluations: u64,
    failures: u64,
    /// Individuals per wall second over the last five generations.
    evaluations_per_second: Option<f64>,
    submitted_unix: i64,
    weight: u32,
    error: String,
}

impl From<&StatusView> for ExperimentJson {
    fn from(s: &StatusView) -> ExperimentJson {
        let StatusView {
            id,
            name,
            request_id,
            state,
            config,
            generation,
            best_fitness,
            evaluations,
            failures,
            error,
            submitted_unix,
            weight,
            rate,
        } = s;
        ExperimentJson {
            id: id.clone(),
            name: name.clone(),
            request_id: request_id.clone(),
            controller: config.controller.to_string(),
            seed: config.seed,
            population: config.population,
            state: state.name(),
            generation: *generation,
            generations: config.generations,
            best_fitness: *best_fitness,
            evaluations: *evaluations,
            failures: *failures,
            evaluations_per_second: *rate,
            submitted_unix: *submitted_unix,
            weight: *weight,
            error: error.clone(),
        }
    }
}

/// A committed generation, as the curves plot it.
#[derive(Debug, Serialize)]
pub(crate) struct GenerationJson {
    generation: u64,
    max: Option<f64>,
    mean: Option<f64>,
    median: Option<f64>,
    min: Option<f64>,
    best_so_far: Option<f64>,
    best_generation: Option<u64>,
    best_index: Option<usize>,
    genome_modules: f64,
    expressed_modules: f64,
    evaluations: usize,
    cache_hits: usize,
    failures: usize,
    wall_seconds: f64,
}

impl From<&GenerationRow> for GenerationJson {
    fn from(g: &GenerationRow) -> GenerationJson {
        let GenerationRow {
            generation,
            fitness,
            best_so_far,
            mean_genome_modules,
            mean_expressed_modules,
            evaluations,
            cache_hits,
            failures,
            wall_seconds,
        } = g;
        let [max, mean, median, min] = FitnessStats::columns(*fitness);
        GenerationJson {
            generation: *generation,
            max,
            mean,
            median,
            min,
            best_so_far: best_so_far.map(|b| b.fitness),
            best_generation: best_so_far.map(|b| b.generation),
            best_index: best_so_far.map(|b| b.index),
            genome_modules: *mean_genome_modules,
            expressed_modules: *mean_expressed_modules,
            evaluations: *evaluations,
            cache_hits: *cache_hits,
            failures: *failures,
            wall_seconds: *wall_seconds,
        }
    }
}

/// `GET /api/experiments`: every experiment, in submission order.
pub(crate) async fn list(State(d): State<Arc<Dashboard>>) -> Json<Vec<ExperimentJson>> {
    Json(d.service.list().iter().map(ExperimentJson::from).collect())
}

/// One experiment with its configuration and every committed generation.
#[derive(Debug, Serialize)]
pub(crate) struct DetailJson {
    #[serde(flatten)]
    experiment: ExperimentJson,
    /// The resolved configuration, as stored.
    config_toml: String,
    history: Vec<GenerationJson>,
}

/// `GET /api/experiments/{id}`.
pub(crate) async fn get(
    State(d): State<Arc<Dashboard>>,
    Path(id): Path<String>,
) -> Result<Json<DetailJson>, ApiError> {
    let experiment = d.service.experiment(&id)?;
    let status = experiment.status();
    let history = experiment
        .live
        .lock()
        .expect("experiment lock")
        .history
        .iter()
        .map(GenerationJson::from)
        .collect();
    Ok(Json(DetailJson {
        experiment: ExperimentJson::from(&status),
        config_toml: status.config.to_toml(),
        history,
    }))
}

/// What the submit form sends.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SubmitBody {
    #[serde(default)]
    name: String,
    request_id: String,
    config_toml: String,
    #[serde(default)]
    weight: u32,
}

#[derive(Debug, Serialize)]
pub(crate) struct Submitted {
    id: String,
    created: bool,
}

/// `POST /api/experiments`: the gRPC `Submit`, with its validation and messages.
pub(crate) async fn submit(
    State(d): State<Arc<Dashboard>>,
    body: Result<Json<SubmitBody>, JsonRejection>,
) -> Result<(StatusCode, Json<Submitted>), ApiError> {
    let Json(body) = body.map_err(|e| ApiError(StatusCode::BAD_REQUEST, e.body_text()))?;
    let service = d.service.clone();
    let (id, created) = tokio::task::spawn_blocking(move || {
        service.submit(&body.request_id, &body.name, &body.config_toml, body.weight)
    })
    .await
    .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))??;
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(Submitted { id, created })))
}

/// `POST /api/experiments/{id}/cancel`.
pub(crate) async fn cancel(
    State(d): State<Arc<Dashboard>>,
    Path(id): Path<String>,
) -> Result<Json<ExperimentJson>, ApiError> {
    Ok(Json(ExperimentJson::from(&d.service.cancel(&id)?)))
}

/// A worker as the workers page shows it.
#[derive(Debug, Serialize)]
pub(crate) struct WorkerJson {
    id: u64,
    address: String,
    threads: usize,
    jobs_done: u64,
    failed_evaluations: u64,
    lost_sessions: u64,
    pace: f64,
    slow: bool,
    joined_seconds_ago: f64,
    /// None for a worker the service was started with (it is dialled, not heartbeating).
    last_heartbeat_seconds_ago: Option<f64>,
}

/// `GET /api/workers`: the pool's workers now.
pub(crate) async fn workers(State(d): State<Arc<Dashboard>>) -> Json<Vec<WorkerJson>> {
    let beats = d.membership.heartbeats();
    Json(
        d.service
            .pool()
            .members()
            .into_iter()
            .map(|m| {
                let crate::scheduler::Member {
                    id,
                    address,
                    threads,
                    answered,
                    failed,
                    lost,
                    pace,
                    slow,
                    joined,
                } = m;
                WorkerJson {
                    id,
                    address,
                    threads,
                    jobs_done: answered,
                    failed_evaluations: failed,
                    lost_sessions: lost,
                    pace,
                    slow,
                    joined_seconds_ago: joined.as_secs_f64(),
                    last_heartbeat_seconds_ago: beats.get(&id).map(Duration::as_secs_f64),
                }
            })
            .collect(),
    )
}

/// Parses an optional whole-number query parameter, naming it when it is not one.
pub(crate) fn number<T: std::str::FromStr>(
    query: &HashMap<String, String>,
    name: &str,
) -> Result<Option<T>, ApiError> {
    query
        .get(name)
        .filter(|v| !v.is_empty())
        .map(|v| {
            v.parse().map_err(|_| {
                ApiError(
                    StatusCode::BAD_REQUEST,
                    format!("{name} must be a whole number, got {v:?}"),
                )
            })
        })
        .transpose()
}

/// An event whose data is `value` as JSON.
fn event<T: Serialize>(name: &str, value: &T) -> Event {
    Event::default()
        .event(name)
        .data(serde_json::to_string(value).expect("serializable"))
}

/// The least time between two list updates of one stream: a page of hundreds of experiments
/// is sent at most this often, however often generations commit.
const LIST_EVERY: Duration = Duration::from_millis(500);

/// An event stream, as a response.
type Events = Response;

/// The stream of `rx`'s events, kept alive, ending when the dashboard stops.
fn stream(rx: tokio::sync::mpsc::Receiver<Event>) -> Events {
    let events = tokio_stream::StreamExt::map(
        tokio_stream::wrappers::ReceiverStream::new(rx),
        Ok::<_, Infallible>,
    );
    Sse::new(events)
        .keep_alive(KeepAlive::default())
        .into_response()
}

/// `GET /api/events`: the whole list as an `experiments` event at once, and again whenever an
/// experiment is submitted or changes (at most every half second).
pub(crate) async fn list_events(State(d): State<Arc<Dashboard>>) -> Events {
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tokio::spawn(async move {
        let mut changes = d.service.subscribe();
        loop {
            changes.borrow_and_update();
            let list: Vec<ExperimentJson> =
                d.service.list().iter().map(ExperimentJson::from).collect();
            if tx.send(event("experiments", &list)).await.is_err() {
                return;
            }
            tokio::select! {
                () = tokio::time::sleep(LIST_EVERY) => {}
                () = d.stop.stopped() => return,
            }
            tokio::select! {
                changed = changes.changed() => if changed.is_err() { return },
                () = d.stop.stopped() => return,
                () = tx.closed() => return,
            }
        }
    });
    stream(rx)
}

/// `GET /api/experiments/{id}/events?from=G`: the experiment's `status` at once, then every
/// committed generation from G on (default 0) as a `generation` event, and the `status` again
/// whenever it changes. Ends after the status that is final; a page reconnecting passes the
/// next generation it lacks as `from`.
pub(crate) async fn events(
    State(d): State<Arc<Dashboard>>,
    Path(id): Path<String>,
    Query(query): Query<HashMap<String, String>>,
) -> Result<Events, ApiError> {
    let mut next: u64 = number(&query, "from")?.unwrap_or(0);
    let experiment = d.service.experiment(&id)?;
    let (tx, rx) = tokio::sync::mpsc::channel(64);
    tokio::spawn(async move {
        let mut changes = experiment.subscribe();
        let mut reported: Option<Phase> = None;
        loop {
            changes.borrow_and_update();
            let (generations, state) = {
                let live = experiment.live.lock().expect("experiment lock");
                let generations: Vec<GenerationJson> = live
                    .history
                    .iter()
                    .filter(|g| g.generation >= next)
                    .map(GenerationJson::from)
                    .collect();
                (generations, live.state)
            };
            for g in generations {
                next = g.generation + 1;
                if tx.send(event("generation", &g)).await.is_err() {
                    return;
                }
            }
            if reported != Some(state) {
                let status = ExperimentJson::from(&experiment.status());
                if tx.send(event("status", &status)).await.is_err() {
                    return;
                }
                reported = Some(state);
            }
            if state.is_final() {
                return;
            }
            tokio::select! {
                changed = changes.changed() => if changed.is_err() { return },
                () = d.stop.stopped() => return,
                () = tx.closed() => return,
            }
        }
    });
    Ok(stream(rx))
}
