//! The jobs a worker holds, queued or running, keyed by what they compute.
//!
//! An evaluation is a pure function of the genome, the settings and the model version, so two
//! jobs with the same genome and settings are the same computation. A worker runs each such
//! computation once at a time: a job that arrives while an identical one is queued or running
//! joins it, and the one episode answers both, each under its own job id. So a worker never
//! holds two copies of one job, even when the master sends a job again after losing the call
//! that first carried it (the first copy's episode may still be running: a running episode is
//! not stopped when its caller goes away).

use modbots_common::{EvalSettings, Genome};
use modbots_proto::ResultSender;
use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};

/// What a job computes: its genome and settings, as text (compared in full, so two different
/// jobs never share a key).
pub(crate) type Key = String;

/// The key of a job.
pub(crate) fn key(genome: &Genome, settings: &EvalSettings) -> Key {
    let mut key = genome.to_json();
    key.push('\n');
    key.push_str(&serde_json::to_string(settings).expect("settings serialize"));
    key
}

/// One call's side of the jobs held: where its results go, and which of its jobs have not
/// started, so that the call can cancel them. A call that stays open for as long as its master
/// is connected (`EvaluateStream`) outlives many of its jobs, so a job abandoned by the master
/// is skipped because it is cancelled, not because its call went away.
pub(crate) struct Call {
    /// Unbounded, so an evaluation thread never waits on a slow client.
    results: ResultSender,
    /// The ids of the call's jobs admitted and not yet started or answered.
    unstarted: Mutex<HashSet<String>>,
}

impl Call {
    /// A call whose results go to `results`.
    pub(crate) fn new(results: ResultSender) -> Arc<Call> {
        Arc::new(Call {
            results,
            unstarted: Mutex::default(),
        })
    }

    /// Where the call's results go.
    pub(crate) fn results(&self) -> &ResultSender {
        &self.results
    }

    /// The caller no longer wants job `job_id`: if it has not started, it will not start for
    /// this call. False when the call holds no such job unstarted (answered, running or never
    /// sent), which is not an error: the master cannot know which of its jobs have started.
    pub(crate) fn cancel(&self, job_id: &str) -> bool {
        self.unstarted().remove(job_id)
    }

    fn unstarted(&self) -> std::sync::MutexGuard<'_, HashSet<String>> {
        self.unstarted
            .lock()
            .expect("a call's unstarted jobs' lock is never poisoned")
    }
}

/// One caller waiting for a computation's result.
pub(crate) struct Waiting {
    /// The caller's id for the job, echoed in its result.
    pub(crate) job_id: String,
    /// The call that sent it.
    pub(crate) call: Arc<Call>,
}

impl Waiting {
    /// Whether the episode is still wanted for this caller as it starts; from then on the job
    /// cannot be cancelled.
    fn starts(&self) -> bool {
        !self.call.results.is_closed() && self.call.unstarted().remove(&self.job_id)
    }
}

/// The computations held, each with the callers waiting for it.
#[derive(Default)]
pub(crate) struct Held(Mutex<HashMap<Key, Vec<Waiting>>>);

impl Held {
    /// Adds `waiting` to the computation `key`: true when it is new (queue it), false when it
    /// joined one already held.
    pub(crate) fn admit(&self, key: &Key, waiting: Waiting) -> bool {
        let mut held = self
            .0
            .lock()
            .expect("the held jobs' lock is never poisoned");
        match held.get_mut(key) {
            Some(callers) => {
                waiting.call.unstarted().insert(waiting.job_id.clone());
                callers.push(waiting);
                false
            }
            None => {
                waiting.call.unstarted().insert(waiting.job_id.clone());
                held.insert(key.clone(), vec![waiting]);
                true
            }
        }
    }

    /// Before an episode starts: whether anyone still waits for it. If every caller has gone
    /// away or cancelled it, the computation is dropped (a later identical job is then new).
    pub(crate) fn start(&self, key: &Key) -> bool {
        let mut held = self
            .0
            .lock()
            .expect("the held jobs' lock is never poisoned");
        let Some(callers) = held.get_mut(key) else {
            return false;
        };
        callers.retain(Waiting::starts);
        if callers.is_empty() {
            held.remove(key);
            return false;
        }
        true
    }

    /// After the episode: every caller waiting for it (the computation is no longer held).
    /// Callers that joined it while it ran get the result too, cancelled or not.
    pub(crate) fn finish(&self, key: &Key) -> Vec<Waiting> {
        let callers = self
            .0
            .lock()
            .expect("the held jobs' lock is never poisoned")
            .remove(key)
            .unwrap_or_default();
        for w in &callers {
            w.call.unstarted().remove(&w.job_id);
        }
        callers
    }

    /// How many computations are held.
    #[cfg(test)]
    fn len(&self) -> usize {
        self.0.lock().unwrap().len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_proto::pb;
    use tonic::Status;

    fn caller(
        id: &str,
    ) -> (
        Waiting,
        tokio::sync::mpsc::UnboundedReceiver<Result<pb::EvalResult, Status>>,
    ) {
        let (results, receive) = tokio::sync::mpsc::unbounded_channel();
        (
            Waiting {
                job_id: id.into(),
                call: Call::new(results),
            },
            receive,
        )
    }

    /// Individual `i` of a random initial population of `kind` and `seed`.
    fn genome(kind: modbots_common::ControllerKind, seed: u64, i: u64) -> Genome {
        Genome::random(
            kind,
            &Default::default(),
            &mut modbots_common::rng::Rng::new(
                seed,
                modbots_common::rng::Stream::Initial { individual: i },
            ),
        )
    }

    #[test]
    fn an_identical_job_joins_the_one_held_and_a_different_one_does_not() {
        let held = Held::default();
        let g = |i| genome(modbots_common::ControllerKind::Sine, 1, i);
        let s = EvalSettings::default();
        let (a, _ra) = caller("3");
        let (b, _rb) = caller("7");
        let (c, _rc) = caller("3");
        let (d, _rd) = caller("1");
        assert!(held.admit(&key(&g(0), &s), a));
        assert!(
            !held.admit(&key(&g(0), &s), b),
            "the same genome and settings join"
        );
        assert!(
            held.admit(&key(&g(1), &s), c),
            "another genome is another computation"
        );
        let other = EvalSettings {
            early_stop: false,
            ..EvalSettings::default()
        };
        assert!(
            held.admit(&key(&g(0), &other), d),
            "other settings are another computation"
        );
        assert_eq!(held.len(), 3);
        assert!(held.start(&key(&g(0), &s)));
        let ids: Vec<String> = held
            .finish(&key(&g(0), &s))
            .into_iter()
            .map(|w| w.job_id)
            .collect();
        assert_eq!(ids, ["3", "7"]);
        assert_eq!(held.len(), 2);
        // Once finished, the same computation is new again.
        let (e, _re) = caller("9");
        assert!(held.admit(&key(&g(0), &s), e));
    }

    #[test]
    fn a_computation_whose_callers_all_left_is_not_started_but_one_still_waited_for_is() {
        let held = Held::default();
        let k = key(
            &genome(modbots_common::ControllerKind::Copy, 2, 0),
            &EvalSettings::default(),
        );
        let (a, ra) = caller("0");
        assert!(held.admit(&k, a));
        drop(ra); // the call that sent it went away before it started
        assert!(!held.start(&k));
        assert_eq!(held.len(), 0);

        // A caller that left while another still waits: the episode runs for the one left.
        let (a, ra) = caller("0");
        let (b, _rb) = caller("5");
        assert!(held.admit(&k, a));
        assert!(!held.admit(&k, b));
        drop(ra);
        assert!(held.start(&k));
        let ids: Vec<String> = held.finish(&k).into_iter().map(|w| w.job_id).collect();
        assert_eq!(ids, ["5"]);
    }

    #[test]
    fn a_cancelled_job_is_not_started_unless_another_caller_still_waits_for_it() {
        let held = Held::default();
        let g = |i| genome(modbots_common::ControllerKind::Sine, 4, i);
        let s = EvalSettings::default();
        // One long-lived call sends two jobs and cancels the first before it starts.
        let (results, _receive) = tokio::sync::mpsc::unbounded_channel();
        let call = Call::new(results);
        let job = |id: &str| Waiting {
            job_id: id.into(),
            call: call.clone(),
        };
        assert!(held.admit(&key(&g(0), &s), job("1.0")));
        assert!(held.admit(&key(&g(1), &s), job("1.1")));
        assert!(call.cancel("1.0"));
        assert!(!call.cancel("1.0"), "a job is cancelled once");
        assert!(!call.cancel("9.9"), "an id never sent is ignored");
        assert!(!held.start(&key(&g(0), &s)), "the cancelled job is skipped");
        assert!(held.start(&key(&g(1), &s)), "the other one runs");
        assert!(!call.cancel("1.1"), "a running job cannot be cancelled");
        let ids: Vec<String> = held
            .finish(&key(&g(1), &s))
            .into_iter()
            .map(|w| w.job_id)
            .collect();
        assert_eq!(ids, ["1.1"]);
        assert!(call.unstarted().is_empty(), "nothing is left to cancel");

        // Cancelled by one caller and still wanted by another: the episode runs for the other.
        let (b, _rb) = caller("7");
        assert!(held.admit(&key(&g(2), &s), job("1.2")));
        assert!(!held.admit(&key(&g(2), &s), b));
        assert!(call.cancel("1.2"));
        assert!(held.start(&key(&g(2), &s)));
        let ids: Vec<String> = held
            .finish(&key(&g(2), &s))
            .into_iter()
            .map(|w| w.job_id)
            .collect();
        assert_eq!(ids, ["7"]);
    }
}
