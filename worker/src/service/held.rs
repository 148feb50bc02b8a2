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
use modbots_proto::pb;
use std::collections::HashMap;
use std::sync::Mutex;
use tonic::Status;

/// Where a call's results go. Unbounded: a call has at most the jobs it sent outstanding, so
/// an evaluation thread never waits on a slow client.
pub(crate) type Results = tokio::sync::mpsc::UnboundedSender<Result<pb::EvalResult, Status>>;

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

/// One caller waiting for a computation's result.
pub(crate) struct Waiting {
    /// The caller's id for the job, echoed in its result.
    pub(crate) job_id: String,
    /// The caller's results.
    pub(crate) results: Results,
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
                callers.push(waiting);
                false
            }
            None => {
                held.insert(key.clone(), vec![waiting]);
                true
            }
        }
    }

    /// Before an episode starts: whether anyone still waits for it. If every caller has gone
    /// away, the computation is dropped (a later identical job is then new).
    pub(crate) fn start(&self, key: &Key) -> bool {
        let mut held = self
            .0
            .lock()
            .expect("the held jobs' lock is never poisoned");
        let Some(callers) = held.get_mut(key) else {
            return false;
        };
        callers.retain(|w| !w.results.is_closed());
        if callers.is_empty() {
            held.remove(key);
            return false;
        }
        true
    }

    /// After the episode: every caller waiting for it (the computation is no longer held).
    pub(crate) fn finish(&self, key: &Key) -> Vec<Waiting> {
        self.0
            .lock()
            .expect("the held jobs' lock is never poisoned")
            .remove(key)
            .unwrap_or_default()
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
                results,
            },
            receive,
        )
    }

    #[test]
    fn an_identical_job_joins_the_one_held_and_a_different_one_does_not() {
        let held = Held::default();
        let g = |i| {
            Genome::random(
                modbots_common::ControllerKind::Sine,
                &Default::default(),
                &mut modbots_common::rng::Rng::new(
                    1,
                    modbots_common::rng::Stream::Initial { individual: i },
                ),
            )
        };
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
            &Genome::random(
                modbots_common::ControllerKind::Copy,
                &Default::default(),
                &mut modbots_common::rng::Rng::new(
                    2,
                    modbots_common::rng::Stream::Initial { individual: 0 },
                ),
            ),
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
}
