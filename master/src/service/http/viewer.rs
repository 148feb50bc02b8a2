//! The viewer's data: a stored individual, its body-tree diagram, and its episode replayed in
//! this process as an animated glTF binary (with the simulator), checked against the stored
//! result. Replays run one at a time, whoever asks, and the last few are kept.

use super::Dashboard;
use super::api::{ApiError, number};
use crate::service::experiment::Experiment;
use crate::store::IndividualRow;
use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use modbots_common::Genome;
use serde::Serialize;
use std::collections::HashMap;
use std::sync::Arc;

/// Which individual: (experiment id, generation, index).
type Key = (String, u64, usize);

/// One replayed episode.
#[derive(Debug)]
pub(crate) struct Replay {
    glb: Vec<u8>,
    /// Whether the replay gave the stored result bit for bit.
    reproduced: bool,
}

/// Replays kept for the viewer.
const KEPT: usize = 8;

/// The replays done and the one running.
#[derive(Default)]
pub(crate) struct Replays {
    /// Held while a replay runs: one at a time, so viewers cannot take the workers' cores.
    running: tokio::sync::Mutex<()>,
    /// The last [`KEPT`], newest last.
    kept: std::sync::Mutex<Vec<(Key, Arc<Replay>)>>,
}

impl Replays {
    fn kept(&self, key: &Key) -> Option<Arc<Replay>> {
        let kept = self.kept.lock().expect("replays lock");
        kept.iter().find(|(k, _)| k == key).map(|(_, r)| r.clone())
    }

    /// The replay of `row`, from the kept ones or made now (after any replay running).
    async fn get(
        &self,
        key: Key,
        row: IndividualRow,
        eval: modbots_common::EvalSettings,
        engine: String,
    ) -> Result<Arc<Replay>, ApiError> {
        if let Some(r) = self.kept(&key) {
            return Ok(r);
        }
        let _one = self.running.lock().await;
        // Made by the replay this one waited for.
        if let Some(r) = self.kept(&key) {
            return Ok(r);
        }
        let replay = tokio::task::spawn_blocking(move || replay(&row, &eval, &engine))
            .await
            .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))??;
        let replay = Arc::new(replay);
        let mut kept = self.kept.lock().expect("replays lock");
        kept.push((key, replay.clone()));
        if kept.len() > KEPT {
            kept.remove(0);
        }
        Ok(replay)
    }
}

/// Re-simulates a stored individual with its experiment's settings, under the model version
/// its experiment was made with (`engine`), recording its motion.
#[cfg(feature = "simulator")]
fn replay(
    row: &IndividualRow,
    eval: &modbots_common::EvalSettings,
    engine: &str,
) -> Result<Replay, ApiError> {
    use modbots_worker::episode::{Probes, evaluate_with};
    let variant = crate::run::replay_model(engine)
        .map_err(|e| ApiError(StatusCode::CONFLICT, format!("{e:#}")))?;
    let genome = genome(row)?;
    let mut motion = modbots_worker::motion::Motion::default();
    let replayed = evaluate_with(
        &genome,
        eval,
        Probes {
            motion: Some(&mut motion),
            variant,
            ..Probes::default()
        },
    );
    let differences = row.evaluation.differences(&replayed);
    if !differences.is_empty() {
        tracing::error!(
            "individual {} of generation {} does not reproduce: {}",
            row.index,
            row.generation,
            differences.join("; ")
        );
    }
    Ok(Replay {
        glb: crate::viz::glb(&motion),
        reproduced: differences.is_empty(),
    })
}

/// Without the simulator nothing is replayed.
#[cfg(not(feature = "simulator"))]
fn replay(
    _: &IndividualRow,
    _: &modbots_common::EvalSettings,
    _: &str,
) -> Result<Replay, ApiError> {
    Err(ApiError(
        StatusCode::NOT_IMPLEMENTED,
        "this modbots was built without the simulator, so it cannot replay episodes".into(),
    ))
}

fn genome(row: &IndividualRow) -> Result<Genome, ApiError> {
    Genome::from_json(&row.genome).map_err(|e| {
        ApiError(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!(
                "stored genome {}/{} does not read: {e}",
                row.generation, row.index
            ),
        )
    })
}

/// The experiment and the individual the query names (`generation`, `individual`; default:
/// the best so far).
async fn chosen(
    d: &Dashboard,
    id: &str,
    query: &HashMap<String, String>,
) -> Result<(Arc<Experiment>, IndividualRow), ApiError> {
    let generation = number(query, "generation")?;
    let index = number(query, "individual")?;
    let experiment = d.service.experiment(id)?;
    let row = experiment.read(generation, index).await?;
    Ok((experiment, row))
}

/// A stored individual as the viewer describes it.
#[derive(Debug, Serialize)]
pub(crate) struct IndividualJson {
    generation: u64,
    index: usize,
    fitness: Option<f64>,
    status: &'static str,
    error: Option<String>,
    genome_modules: usize,
    expressed_modules: usize,
    early_stopped: bool,
    stop_time: f64,
    parent: Option<usize>,
    cached: bool,
}

/// `GET /api/experiments/{id}/individual?generation=G&individual=I`.
pub(crate) async fn individual(
    State(d): State<Arc<Dashboard>>,
    Path(id): Path<String>,
    Query(query): Query<HashMap<String, String>>,
) -> Result<Json<IndividualJson>, ApiError> {
    let (_, row) = chosen(&d, &id, &query).await?;
    let e = &row.evaluation;
    Ok(Json(IndividualJson {
        generation: row.generation,
        index: row.index,
        fitness: e.fitness,
        status: e.status.name(),
        error: e.status.reason().map(str::to_string),
        genome_modules: e.genome_modules,
        expressed_modules: e.expressed.len(),
        early_stopped: e.early_stopped,
        stop_time: e.stop_time,
        parent: row.parent,
        cached: row.cached,
    }))
}

/// `GET /api/experiments/{id}/individual/body.svg?…`: the body tree, pruned modules marked
/// (from the stored evaluation: no simulation).
pub(crate) async fn body_svg(
    State(d): State<Arc<Dashboard>>,
    Path(id): Path<String>,
    Query(query): Query<HashMap<String, String>>,
) -> Result<Response, ApiError> {
    let (_, row) = chosen(&d, &id, &query).await?;
    let shape = genome(&row)?.shape();
    let mut expressed = vec![false; shape.len()];
    for &m in &row.evaluation.expressed {
        if let Some(e) = expressed.get_mut(m) {
            *e = true;
        }
    }
    let title = format!(
        "experiment {id}, generation {}, individual {}: {} of {} modules expressed",
        row.generation,
        row.index,
        row.evaluation.expressed.len(),
        shape.len()
    );
    let svg = crate::viz::body_diagram(&shape, &expressed, &title);
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

/// `GET /api/experiments/{id}/individual/episode.glb?…`: the replayed episode. The header
/// `x-modbots-reproduced` says whether the replay gave the stored result bit for bit.
pub(crate) async fn episode_glb(
    State(d): State<Arc<Dashboard>>,
    Path(id): Path<String>,
    Query(query): Query<HashMap<String, String>>,
) -> Result<Response, ApiError> {
    let (experiment, row) = chosen(&d, &id, &query).await?;
    let eval = experiment.config.eval.clone();
    let key = (id.clone(), row.generation, row.index);
    let name = format!("{id}-g{}-i{}.glb", row.generation, row.index);
    let engine = experiment.engine.clone();
    let replay = d.replays.get(key, row, eval, engine).await?;
    let mut response = (
        [(header::CONTENT_TYPE, "model/gltf-binary")],
        replay.glb.clone(),
    )
        .into_response();
    let headers = response.headers_mut();
    headers.insert(
        "x-modbots-reproduced",
        HeaderValue::from_static(if replay.reproduced { "true" } else { "false" }),
    );
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{name}\"")) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(response)
}
