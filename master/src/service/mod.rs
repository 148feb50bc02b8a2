//! `modbots serve`: a long-running master that gRPC clients submit experiments to.
//!
//! Every experiment runs the ordinary GA loop on its own thread with its own run store
//! (`<data>/runs/<id>/run.sqlite`), and all of them share one pool of workers, on which they
//! take turns in proportion to their weights (see [`WorkerPool::evaluate_batch`]). The experiment
//! table (`<data>/experiments.sqlite`) outlives the process: a restarted `serve` resumes every
//! experiment that was queued or running, from its last committed generation, with results
//! identical to an uninterrupted run.
//!
//! Layers: [`experiment`] (one experiment's life), this module (the set of experiments),
//! `api` (the `Experiments` gRPC handlers and the server, [`run`]), `workers` (workers joining
//! and their heartbeats), `convert` (the messages), `client` (the command-line clients' side),
//! `http` (the dashboard in a browser, over the same calls as the gRPC service).

mod api;
pub mod client;
mod convert;
mod experiment;
mod http;
mod workers;

pub use api::{ServeOptions, run};
pub use http::HttpOptions;

use crate::scheduler::{Weighted, WorkerPool};
use crate::stop::Stop;
use crate::store::{
    EXPERIMENT_TABLE_FILE, ExperimentRow, ExperimentState as State, ExperimentTable, unix_now,
};
use experiment::{Changes, Experiment, StatusView};
use modbots_common::experiment::ExperimentConfig;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The most TOML a spec may have.
pub(crate) const MAX_SPEC_BYTES: usize = 64 * 1024;
/// The largest weight an experiment may have.
pub(crate) const MAX_WEIGHT: u32 = 64;
const MAX_REQUEST_ID: usize = 128;
const MAX_NAME: usize = 200;

/// Why a request was refused; each maps to one gRPC status.
#[derive(Debug, thiserror::Error)]
pub(crate) enum Refusal {
    #[error("{0}")]
    Invalid(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    NotNow(String),
    #[error("{0:#}")]
    Internal(anyhow::Error),
}

impl From<anyhow::Error> for Refusal {
    fn from(e: anyhow::Error) -> Self {
        Refusal::Internal(e)
    }
}

/// The service's state, shared by the gRPC handlers and the experiment threads.
pub(crate) struct Service {
    data: PathBuf,
    table: Mutex<ExperimentTable>,
    experiments: Mutex<Vec<Arc<Experiment>>>,
    pool: Arc<WorkerPool>,
    /// The parent of every experiment's stop: requested when the service shuts down.
    stop: Stop,
    /// At most this many experiments run at once (None: no limit).
    max_running: Option<usize>,
    /// Experiments whose threads run now.
    running: Mutex<usize>,
    threads: Mutex<Vec<std::thread::JoinHandle<()>>>,
    /// Requested when an experiment meets an error the service cannot go on with (a full file
    /// system); the service then stops with [`Service::fatal`].
    fatal_stop: Stop,
    fatal: Mutex<Option<anyhow::Error>>,
    /// Bumped whenever an experiment is submitted or changes.
    changes: Changes,
}

impl Service {
    /// Opens (or creates) the data directory and restarts every unfinished experiment, at most
    /// `max_running` at once: the ones that were running first, then the queued ones, each in
    /// submission order.
    pub(crate) fn start(
        data: &Path,
        pool: Arc<WorkerPool>,
        max_running: Option<usize>,
    ) -> anyhow::Result<Arc<Service>> {
        std::fs::create_dir_all(data.join("runs"))
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", data.display()))?;
        let table = ExperimentTable::open(&data.join(EXPERIMENT_TABLE_FILE))?;
        let rows = table.all()?;
        let service = Arc::new(Service {
            data: data.to_path_buf(),
            table: Mutex::new(table),
            experiments: Mutex::new(Vec::new()),
            pool,
            stop: Stop::new(),
            max_running,
            running: Mutex::new(0),
            threads: Mutex::new(Vec::new()),
            fatal_stop: Stop::new(),
            fatal: Mutex::new(None),
            changes: Arc::new(tokio::sync::watch::channel(0).0),
        });
        for row in rows {
            let config = ExperimentConfig::from_toml(&row.config_toml).map_err(|e| {
                anyhow::anyhow!(
                    "experiment {} has a stored config that no longer reads: {e}",
                    row.id
                )
            })?;
            let experiment = Arc::new(Experiment::new(
                &row,
                config,
                service.run_dir(&row.id),
                service.stop.child(),
                service.changes.clone(),
            )?);
            if !row.state.is_final() {
                tracing::info!(id = %row.id, "resuming");
            }
            service
                .experiments
                .lock()
                .expect("experiments lock")
                .push(experiment);
        }
        service.admit();
        // Experiments that were running but found no room under a lower limit wait as queued.
        for e in service.experiments.lock().expect("experiments lock").iter() {
            if !e.admitted() && e.state() == State::Running {
                e.set_state(&service.table, State::Queued, "");
            }
        }
        Ok(service)
    }

    fn run_dir(&self, id: &str) -> PathBuf {
        self.data.join("runs").join(id)
    }

    /// Starts waiting experiments while the limit allows: those that were running when the
    /// service last stopped first, then the queued ones, each in submission order. Called at
    /// start, on every submit, and whenever an experiment's thread ends.
    fn admit(self: &Arc<Self>) {
        if self.stop.requested() {
            return;
        }
        let mut running = self.running.lock().expect("admission lock");
        let waiting: Vec<Arc<Experiment>> = self
            .experiments
            .lock()
            .expect("experiments lock")
            .iter()
            .filter(|e| !e.admitted() && !e.state().is_final())
            .cloned()
            .collect();
        let (resumed, queued): (Vec<_>, Vec<_>) = waiting
            .into_iter()
            .partition(|e| e.state() == State::Running);
        for experiment in resumed.into_iter().chain(queued) {
            if self.max_running.is_some_and(|m| *running >= m) {
                break;
            }
            if !experiment.admit() {
                continue;
            }
            *running += 1;
            let service = self.clone();
            let handle = std::thread::Builder::new()
                .name(experiment.id.clone())
                .spawn(move || {
                    let pool = Weighted(&*service.pool, experiment.weight);
                    if let Err(e) = experiment.run(&pool, &service.table) {
                        service.fatal.lock().expect("fatal lock").get_or_insert(e);
                        service.fatal_stop.request();
                    }
                    *service.running.lock().expect("admission lock") -= 1;
                    service.admit();
                })
                .expect("spawn an experiment thread");
            self.threads.lock().expect("threads lock").push(handle);
        }
    }

    /// Completes once an experiment met an error the service cannot go on with.
    pub(crate) async fn failed(&self) {
        self.fatal_stop.stopped().await;
    }

    /// That error, taken (the first one, if several experiments met one).
    pub(crate) fn take_fatal(&self) -> Option<anyhow::Error> {
        self.fatal.lock().expect("fatal lock").take()
    }

    fn find(&self, id: &str) -> Result<Arc<Experiment>, Refusal> {
        self.experiments
            .lock()
            .expect("experiments lock")
            .iter()
            .find(|e| e.id == id)
            .cloned()
            .ok_or_else(|| Refusal::NotFound(format!("no experiment {id:?}")))
    }

    /// Accepts a spec; returns the experiment's id and whether this call created it. A weight
    /// of 0 means 1.
    pub(crate) fn submit(
        self: &Arc<Self>,
        request_id: &str,
        name: &str,
        spec: &str,
        weight: u32,
    ) -> Result<(String, bool), Refusal> {
        let weight = weight.max(1);
        if weight > MAX_WEIGHT {
            return Err(Refusal::Invalid(format!(
                "weight must be 1 to {MAX_WEIGHT}, got {weight}"
            )));
        }
        if request_id.is_empty()
            || request_id.len() > MAX_REQUEST_ID
            || !request_id.bytes().all(|b| b.is_ascii_graphic())
        {
            return Err(Refusal::Invalid(format!(
                "request_id must be 1 to {MAX_REQUEST_ID} printable ASCII characters without spaces"
            )));
        }
        if name.chars().count() > MAX_NAME || name.chars().any(char::is_control) {
            return Err(Refusal::Invalid(format!(
                "name must be at most {MAX_NAME} characters without control characters"
            )));
        }
        if spec.len() > MAX_SPEC_BYTES {
            return Err(Refusal::Invalid(format!(
                "config_toml is {} bytes; at most {MAX_SPEC_BYTES} are accepted",
                spec.len()
            )));
        }
        let config = ExperimentConfig::from_toml(spec)
            .map_err(|e| Refusal::Invalid(format!("config_toml: {e}")))?;
        config
            .check()
            .map_err(|e| Refusal::Invalid(format!("config_toml: {e}")))?;
        let resolved = config.to_toml();
        // One lock over lookup and insert, so two racing retries create one experiment.
        let mut table = self.table.lock().expect("experiment table lock");
        if let Some(id) = table.by_request(request_id)? {
            let existing = self.find(&id)?;
            if existing.config != config || existing.name != name || existing.weight != weight {
                return Err(Refusal::Conflict(format!(
                    "request_id {request_id:?} already created experiment {id} with a different spec"
                )));
            }
            return Ok((id, false));
        }
        let row: ExperimentRow = table.insert(request_id, name, &resolved, weight, unix_now())?;
        drop(table);
        let id = row.id.clone();
        let experiment = Arc::new(Experiment::new(
            &row,
            config,
            self.run_dir(&id),
            self.stop.child(),
            self.changes.clone(),
        )?);
        self.experiments
            .lock()
            .expect("experiments lock")
            .push(experiment.clone());
        self.changes.send_modify(|v| *v += 1);
        tracing::info!(%id, request_id, "experiment submitted");
        drop(experiment);
        self.admit();
        Ok((id, true))
    }

    pub(crate) fn list(&self) -> Vec<StatusView> {
        self.experiments
            .lock()
            .expect("experiments lock")
            .iter()
            .map(|e| e.status())
            .collect()
    }

    pub(crate) fn get(&self, id: &str) -> Result<StatusView, Refusal> {
        Ok(self.find(id)?.status())
    }

    /// A receiver that sees every later submission and change of any experiment.
    pub(crate) fn subscribe(&self) -> tokio::sync::watch::Receiver<u64> {
        self.changes.subscribe()
    }

    /// The worker pool the experiments share.
    pub(crate) fn pool(&self) -> Arc<WorkerPool> {
        self.pool.clone()
    }

    pub(crate) fn experiment(&self, id: &str) -> Result<Arc<Experiment>, Refusal> {
        self.find(id)
    }

    pub(crate) fn cancel(&self, id: &str) -> Result<StatusView, Refusal> {
        let e = self.find(id)?;
        if !e.cancel(&self.table) {
            return Err(Refusal::NotNow(format!(
                "experiment {id} has already ended ({})",
                e.state().name()
            )));
        }
        Ok(e.status())
    }

    /// Asks every experiment to stop after the episodes in flight, to be resumed by the next
    /// `serve`; returns at once.
    pub(crate) fn pause_all(&self) {
        self.stop.request();
    }

    /// Stops every experiment and waits for their threads (blocking).
    pub(crate) fn shut_down(&self) {
        self.pause_all();
        let threads: Vec<_> = self
            .threads
            .lock()
            .expect("threads lock")
            .drain(..)
            .collect();
        for t in threads {
            let _ = t.join();
        }
    }
}
