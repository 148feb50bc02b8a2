//! One experiment of the service: its identity and configuration, its live state (what Get and
//! Watch report), and the thread that runs it through the ordinary `run` loop on the shared
//! worker pool, so a served experiment stores, resumes and replays exactly like `modbots run`.

use super::registry::Registry;
use crate::remote::RemotePool;
use crate::run::{Evaluators, STORE_FILE, run};
use crate::stop::{Stop, Stopped};
use crate::store::{GenerationRow, IndividualRow, Store};
use modbots_common::experiment::ExperimentConfig;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Where an experiment is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum State {
    Queued,
    Running,
    Finished,
    Cancelled,
    Failed,
}

impl State {
    pub(crate) fn as_str(self) -> &'static str {
        match self {
            State::Queued => "queued",
            State::Running => "running",
            State::Finished => "finished",
            State::Cancelled => "cancelled",
            State::Failed => "failed",
        }
    }

    pub(crate) fn parse(s: &str) -> Option<State> {
        [
            State::Queued,
            State::Running,
            State::Finished,
            State::Cancelled,
            State::Failed,
        ]
        .into_iter()
        .find(|st| st.as_str() == s)
    }

    /// No more generations will come.
    pub(crate) fn is_final(self) -> bool {
        matches!(self, State::Finished | State::Cancelled | State::Failed)
    }
}

/// A read of a stored individual waiting for a running experiment's next commit (the run holds
/// its store exclusively in between).
pub(crate) struct PendingRead {
    pub(crate) generation: u64,
    /// The individual, or None for the generation's best.
    pub(crate) index: Option<usize>,
    pub(crate) reply: tokio::sync::oneshot::Sender<anyhow::Result<Option<IndividualRow>>>,
}

/// What changes while an experiment runs.
pub(crate) struct Live {
    pub(crate) state: State,
    pub(crate) error: String,
    /// Every committed generation, by number.
    pub(crate) history: Vec<GenerationRow>,
    /// Reads to answer at the next commit; only while running.
    pub(crate) reads: Vec<PendingRead>,
}

/// Reads `index` (or the best) of `generation` from an open store.
pub(crate) fn read_row(
    store: &Store,
    generation: u64,
    index: Option<usize>,
) -> anyhow::Result<Option<IndividualRow>> {
    Ok(match index {
        Some(i) => store.individuals(generation)?.into_iter().nth(i),
        None => store.generation_best(generation)?,
    })
}

/// A snapshot for Get, List and Watch.
#[derive(Debug, Clone)]
pub(crate) struct Status {
    pub(crate) id: String,
    pub(crate) name: String,
    pub(crate) request_id: String,
    pub(crate) state: State,
    pub(crate) config: ExperimentConfig,
    pub(crate) generation: Option<u64>,
    pub(crate) best_fitness: Option<f64>,
    pub(crate) evaluations: u64,
    pub(crate) failures: u64,
    pub(crate) error: String,
    pub(crate) submitted_unix: i64,
}

pub(crate) struct Experiment {
    pub(crate) id: String,
    pub(crate) name: String,
    pub(crate) request_id: String,
    pub(crate) config: ExperimentConfig,
    pub(crate) submitted_unix: i64,
    /// Its run directory.
    pub(crate) dir: PathBuf,
    stop: Stop,
    /// Set by Cancel, so a stop is told apart from the service shutting down (after which the
    /// experiment resumes on restart).
    cancelled: AtomicBool,
    pub(crate) live: Mutex<Live>,
    /// Bumped on every change of `live`; Watch streams wait on it.
    changed: tokio::sync::watch::Sender<u64>,
}

impl Experiment {
    pub(crate) fn new(
        row: &super::registry::Row,
        config: ExperimentConfig,
        dir: PathBuf,
    ) -> anyhow::Result<Experiment> {
        // A resumed experiment starts with the generations its store already holds.
        let mut history = Vec::new();
        if dir.join(STORE_FILE).exists() {
            let store = Store::open(&dir.join(STORE_FILE))?;
            store.check_schema()?;
            if let Some(last) = store.last_generation()? {
                for g in 0..=last {
                    if let Some(row) = store.generation(g)? {
                        history.push(row);
                    }
                }
            }
            store.close()?;
        }
        Ok(Experiment {
            id: row.id.clone(),
            name: row.name.clone(),
            request_id: row.request_id.clone(),
            config,
            submitted_unix: row.submitted_unix,
            dir,
            stop: Stop::new(),
            cancelled: AtomicBool::new(false),
            live: Mutex::new(Live {
                state: row.state,
                error: row.error.clone(),
                history,
                reads: Vec::new(),
            }),
            changed: tokio::sync::watch::channel(0).0,
        })
    }

    pub(crate) fn status(&self) -> Status {
        let live = self.live.lock().expect("experiment lock");
        let last = live.history.last();
        Status {
            id: self.id.clone(),
            name: self.name.clone(),
            request_id: self.request_id.clone(),
            state: live.state,
            config: self.config.clone(),
            generation: last.map(|g| g.generation),
            best_fitness: last.and_then(|g| g.best_so_far),
            evaluations: live.history.iter().map(|g| g.evaluations as u64).sum(),
            failures: live.history.iter().map(|g| g.failures as u64).sum(),
            error: live.error.clone(),
            submitted_unix: self.submitted_unix,
        }
    }

    /// A receiver that sees every later change.
    pub(crate) fn subscribe(&self) -> tokio::sync::watch::Receiver<u64> {
        self.changed.subscribe()
    }

    fn set_state(&self, registry: &Mutex<Registry>, state: State, error: &str) {
        {
            let mut live = self.live.lock().expect("experiment lock");
            live.state = state;
            live.error = error.to_string();
            if state != State::Running {
                // The store is free again: dropping the replies sends the readers to it.
                live.reads.clear();
            }
        }
        if let Err(e) = registry
            .lock()
            .expect("registry lock")
            .set_state(&self.id, state, error)
        {
            tracing::error!(id = %self.id, "cannot record the state {}: {e:#}", state.as_str());
        }
        self.changed.send_modify(|v| *v += 1);
    }

    /// Asks a running experiment to stop for good. Returns false if it had already ended.
    pub(crate) fn cancel(&self, registry: &Mutex<Registry>) -> bool {
        let state = self.live.lock().expect("experiment lock").state;
        if state.is_final() {
            return state == State::Cancelled;
        }
        self.cancelled.store(true, Ordering::SeqCst);
        self.stop.request();
        if state == State::Queued {
            self.set_state(registry, State::Cancelled, "");
        }
        true
    }

    /// Stops the experiment because the service is shutting down: its state stays, and the
    /// next `modbots serve` resumes it.
    pub(crate) fn pause(&self) {
        self.stop.request();
    }

    /// Runs the experiment to its end (or until stopped) on `pool`. Called on its own thread.
    pub(crate) fn run(&self, pool: Arc<RemotePool>, registry: &Mutex<Registry>) {
        if self.stop.requested() {
            return;
        }
        self.set_state(registry, State::Running, "");
        tracing::info!(id = %self.id, controller = %self.config.controller, seed = self.config.seed, "experiment started");
        let evaluators = Evaluators::Shared(pool, self.stop.clone());
        let result = run(self.config.clone(), &self.dir, &evaluators, |g, store| {
            let reads = {
                let mut live = self.live.lock().expect("experiment lock");
                live.history.push(g.clone());
                std::mem::take(&mut live.reads)
            };
            for r in reads {
                let _ = r.reply.send(read_row(store, r.generation, r.index));
            }
            self.changed.send_modify(|v| *v += 1);
        });
        // Stopped for shutdown, the state stays Running: free the readers waiting for a commit.
        self.live.lock().expect("experiment lock").reads.clear();
        match result {
            Ok(_) => {
                tracing::info!(id = %self.id, "experiment finished");
                self.set_state(registry, State::Finished, "");
            }
            Err(e) if e.is::<Stopped>() => {
                if self.cancelled.load(Ordering::SeqCst) {
                    tracing::info!(id = %self.id, "experiment cancelled");
                    self.set_state(registry, State::Cancelled, "");
                } else {
                    tracing::info!(id = %self.id, "experiment paused for shutdown");
                }
            }
            Err(e) => {
                tracing::error!(id = %self.id, "experiment failed: {e:#}");
                self.set_state(registry, State::Failed, &format!("{e:#}"));
            }
        }
    }
}
