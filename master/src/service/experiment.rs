//! One experiment of the service: its identity and configuration, its live state (what Get and
//! Watch report), and the thread that runs it through the ordinary `run` loop on the shared
//! worker pool, so a served experiment stores, resumes and replays exactly like `modbots run`.

use super::Refusal;
use crate::run::run;
use crate::scheduler::Evaluate;
use crate::stop::{Stop, Stopped};
use crate::store::{
    ExperimentRow, ExperimentState as State, ExperimentTable, GenerationRow, IndividualRow,
    RunStore, STORE_FILE,
};
use modbots_common::experiment::ExperimentConfig;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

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
    store: &RunStore,
    generation: u64,
    index: Option<usize>,
) -> anyhow::Result<Option<IndividualRow>> {
    Ok(match index {
        Some(i) => store.individual(generation, i)?,
        None => store.generation_best(generation)?,
    })
}

/// The refusal when the asked-for individual does not exist.
fn missing(generation: u64, index: Option<usize>) -> Refusal {
    Refusal::NotFound(match index {
        Some(i) => format!("generation {generation} has no individual {i}"),
        None => format!("generation {generation} has no individual with a fitness"),
    })
}

/// Individual `index` of `generation`, or its best when `index` is None, from a store no run
/// holds.
fn read_unheld(
    dir: &Path,
    generation: u64,
    index: Option<usize>,
) -> Result<IndividualRow, Refusal> {
    let store = RunStore::open_read_only(&dir.join(STORE_FILE))?;
    read_row(&store, generation, index)?.ok_or_else(|| missing(generation, index))
}

/// Individuals per wall second over `recent` generations.
fn rate(recent: &[GenerationRow]) -> Option<f64> {
    let seconds: f64 = recent.iter().map(|g| g.wall_seconds).sum();
    let individuals: usize = recent.iter().map(|g| g.evaluations).sum();
    (seconds > 0.0).then(|| individuals as f64 / seconds)
}

/// A snapshot for Get, List and Watch.
#[derive(Debug, Clone)]
pub(crate) struct StatusView {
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
    pub(crate) weight: u32,
    /// Individuals per wall second over its last [`RATE_WINDOW`] committed generations (None
    /// before the first commit).
    pub(crate) rate: Option<f64>,
}

/// The generations the evaluation rate of a [`StatusView`] is taken over.
const RATE_WINDOW: usize = 5;

pub(crate) struct Experiment {
    pub(crate) id: String,
    pub(crate) name: String,
    pub(crate) request_id: String,
    pub(crate) config: ExperimentConfig,
    pub(crate) submitted_unix: i64,
    /// Its share of the workers: dispatch slots per worker thread.
    pub(crate) weight: u32,
    /// Its run directory.
    pub(crate) dir: PathBuf,
    /// The model it was made under (a store's `meta.engine`): this build's for a new
    /// experiment, and what its store says for one the service found stored, which may be
    /// an earlier version's (the viewer replays it under that version).
    pub(crate) engine: String,
    stop: Stop,
    /// Whether the service has started its thread (admission).
    launched: AtomicBool,
    /// Set by Cancel, so a stop is told apart from the service shutting down (after which the
    /// experiment resumes on restart).
    cancelled: AtomicBool,
    pub(crate) live: Mutex<Live>,
    /// Bumped on every change of `live`; Watch streams wait on it.
    changed: tokio::sync::watch::Sender<u64>,
    /// The service's: bumped on every change of any experiment (the dashboard's list).
    any_changed: Changes,
}

/// A counter bumped on every change of any of the service's experiments.
pub(crate) type Changes = std::sync::Arc<tokio::sync::watch::Sender<u64>>;

impl Experiment {
    /// The experiment of a table row, with its run directory `dir` and a `stop` of its own
    /// (a child of the service's).
    pub(crate) fn new(
        row: &ExperimentRow,
        config: ExperimentConfig,
        dir: PathBuf,
        stop: Stop,
        any_changed: Changes,
    ) -> anyhow::Result<Experiment> {
        // A resumed experiment starts with the generations its store already holds.
        let mut history = Vec::new();
        let mut engine = None;
        if dir.join(STORE_FILE).exists() {
            // Only read, so that an old schema is not migrated here: a run of another model
            // version is refused by `run` before it writes, and its file kept as it is. A store
            // that cannot be opened read-only (say, a crashed run's write-ahead log without
            // its shared memory) is opened as its owner would open it.
            let path = dir.join(STORE_FILE);
            let store = match RunStore::open_read_only(&path) {
                Ok(store) => store,
                Err(_) => RunStore::open(&path)?,
            };
            history = store.generations()?;
            engine = store.meta("engine")?;
            store.close()?;
        }
        Ok(Experiment {
            id: row.id.clone(),
            name: row.name.clone(),
            request_id: row.request_id.clone(),
            config,
            submitted_unix: row.submitted_unix,
            weight: row.weight,
            dir,
            engine: engine.unwrap_or_else(|| modbots_common::ModelVersion::CURRENT.identity()),
            stop,
            launched: AtomicBool::new(false),
            cancelled: AtomicBool::new(false),
            live: Mutex::new(Live {
                state: row.state,
                error: row.error.clone(),
                history,
                reads: Vec::new(),
            }),
            changed: tokio::sync::watch::channel(0).0,
            any_changed,
        })
    }

    pub(crate) fn status(&self) -> StatusView {
        let live = self.live.lock().expect("experiment lock");
        let last = live.history.last();
        StatusView {
            id: self.id.clone(),
            name: self.name.clone(),
            request_id: self.request_id.clone(),
            state: live.state,
            config: self.config.clone(),
            generation: last.map(|g| g.generation),
            best_fitness: last.and_then(|g| g.best_so_far).map(|b| b.fitness),
            evaluations: live.history.iter().map(|g| g.evaluations as u64).sum(),
            failures: live.history.iter().map(|g| g.failures as u64).sum(),
            error: live.error.clone(),
            submitted_unix: self.submitted_unix,
            weight: self.weight,
            rate: rate(&live.history[live.history.len().saturating_sub(RATE_WINDOW)..]),
        }
    }

    /// A stored individual, as the `Results` call and the dashboard's viewer ask for one:
    /// `index` of `generation` (default: the last committed one); without `index`, the best of
    /// `generation`; with neither, the best so far. A running experiment's store is read at its
    /// next commit (the run holds it in between); any other's directly.
    pub(crate) async fn read(
        &self,
        generation: Option<u64>,
        index: Option<usize>,
    ) -> Result<IndividualRow, Refusal> {
        let last = self
            .live
            .lock()
            .expect("experiment lock")
            .history
            .last()
            .map(|g| (g.generation, g.best_so_far));
        let Some((last, best)) = last else {
            return Err(Refusal::NotFound(format!(
                "experiment {} has no committed generation",
                self.id
            )));
        };
        let (generation, index) = match (generation, index) {
            (Some(g), _) if g > last => {
                return Err(Refusal::NotFound(format!(
                    "generation {g} is not committed (the last is {last})"
                )));
            }
            (g, Some(i)) => (g.unwrap_or(last), Some(i)),
            (Some(g), None) => (g, None),
            (None, None) => match best {
                Some(b) => (b.generation, Some(b.index)),
                None => {
                    return Err(Refusal::NotFound("no individual has a fitness".into()));
                }
            },
        };
        let (reply, answer) = tokio::sync::oneshot::channel();
        let waiting = {
            let mut live = self.live.lock().expect("experiment lock");
            let running = live.state == State::Running;
            if running {
                live.reads.push(PendingRead {
                    generation,
                    index,
                    reply,
                });
            }
            running
        };
        // A dropped reply (the run stopped in between) sends the reader to the store.
        let answered = if waiting { answer.await.ok() } else { None };
        match answered {
            Some(read) => read?.ok_or_else(|| missing(generation, index)),
            None => {
                let dir = self.dir.clone();
                tokio::task::spawn_blocking(move || read_unheld(&dir, generation, index))
                    .await
                    .map_err(|e| Refusal::Internal(e.into()))?
            }
        }
    }

    /// Where it is in its life.
    pub(crate) fn state(&self) -> State {
        self.live.lock().expect("experiment lock").state
    }

    /// Marks the experiment admitted; false if it already was.
    pub(crate) fn admit(&self) -> bool {
        !self.launched.swap(true, Ordering::SeqCst)
    }

    /// Whether it was admitted (its thread started).
    pub(crate) fn admitted(&self) -> bool {
        self.launched.load(Ordering::SeqCst)
    }

    /// Tells the watchers of this experiment and of the service that something changed.
    fn bump(&self) {
        self.changed.send_modify(|v| *v += 1);
        self.any_changed.send_modify(|v| *v += 1);
    }

    /// A receiver that sees every later change.
    pub(crate) fn subscribe(&self) -> tokio::sync::watch::Receiver<u64> {
        self.changed.subscribe()
    }

    pub(crate) fn set_state(&self, table: &Mutex<ExperimentTable>, state: State, error: &str) {
        {
            let mut live = self.live.lock().expect("experiment lock");
            live.state = state;
            live.error = error.to_string();
            if state != State::Running {
                // The store is free again: dropping the replies sends the readers to it.
                live.reads.clear();
            }
        }
        if let Err(e) = table
            .lock()
            .expect("experiment table lock")
            .set_state(&self.id, state, error)
        {
            tracing::error!(id = %self.id, "cannot record the state {}: {e:#}", state.name());
        }
        self.bump();
    }

    /// Asks a running experiment to stop for good. Returns false if it had already ended.
    pub(crate) fn cancel(&self, table: &Mutex<ExperimentTable>) -> bool {
        let state = self.state();
        if state.is_final() {
            return state == State::Cancelled;
        }
        self.cancelled.store(true, Ordering::SeqCst);
        self.stop.request();
        if state == State::Queued {
            self.set_state(table, State::Cancelled, "");
        }
        true
    }

    /// Runs the experiment to its end (or until stopped) on `pool`. Called on its own thread.
    /// A stop that is not a Cancel (the service shutting down) leaves its state as it is, and
    /// the next `modbots serve` resumes it.
    /// Runs the experiment to its end, a stop or a failure, and records which. A full file
    /// system is not the experiment's failure: it is returned instead, for the service to stop
    /// on, and the experiment stays running in the table, to resume once there is space.
    pub(crate) fn run(
        &self,
        pool: &dyn Evaluate,
        table: &Mutex<ExperimentTable>,
    ) -> Result<(), anyhow::Error> {
        if self.stop.requested() {
            return Ok(());
        }
        self.set_state(table, State::Running, "");
        tracing::info!(id = %self.id, controller = %self.config.controller, seed = self.config.seed, "experiment started");
        let result = run(
            self.config.clone(),
            &self.dir,
            pool,
            &self.stop,
            |g, store| {
                let reads = {
                    let mut live = self.live.lock().expect("experiment lock");
                    live.history.push(g.clone());
                    std::mem::take(&mut live.reads)
                };
                for r in reads {
                    let _ = r.reply.send(read_row(store, r.generation, r.index));
                }
                self.bump();
            },
        );
        // Stopped for shutdown, the state stays Running: free the readers waiting for a commit.
        self.live.lock().expect("experiment lock").reads.clear();
        match result {
            Ok(_) => {
                tracing::info!(id = %self.id, "experiment finished");
                self.set_state(table, State::Finished, "");
            }
            Err(e) if e.is::<Stopped>() => {
                if self.cancelled.load(Ordering::SeqCst) {
                    tracing::info!(id = %self.id, "experiment cancelled");
                    self.set_state(table, State::Cancelled, "");
                } else {
                    tracing::info!(id = %self.id, "experiment paused for shutdown");
                }
            }
            Err(e) if e.is::<crate::store::DiskFull>() => {
                tracing::error!(id = %self.id, "experiment stopped: {e:#}");
                return Err(e);
            }
            Err(e) => {
                tracing::error!(id = %self.id, "experiment failed: {e:#}");
                self.set_state(table, State::Failed, &format!("{e:#}"));
            }
        }
        Ok(())
    }
}
