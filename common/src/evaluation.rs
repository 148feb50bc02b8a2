//! The evaluation contract: what a worker returns for a genome, and the rules a result must obey.
//!
//! An evaluation is a pure function of (genome, [`crate::EvalSettings`], model version; see
//! [`crate::model`]). The worker produces [`Evaluation`]s, the master consumes, caches and stores
//! them, and the wire carries them; all three share this one definition, so a field added here
//! must be handled everywhere (every mapping destructures it).

/// How an evaluation ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Status {
    /// A fitness was measured.
    Ok,
    /// The health guard ended the episode (a non-finite state, an absurd speed, or an engine
    /// panic). It is deterministic, so it is a result to record, never a fitness.
    Failed {
        /// What went wrong, for the record.
        reason: String,
    },
}

impl Status {
    /// The name the store and the command line use: `ok` or `failed`.
    pub fn name(&self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Failed { .. } => "failed",
        }
    }

    /// Why the evaluation failed, if it did.
    pub fn reason(&self) -> Option<&str> {
        match self {
            Status::Ok => None,
            Status::Failed { reason } => Some(reason),
        }
    }
}

/// The result of one evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Ok or failed.
    pub status: Status,
    /// Planar (x–z) distance of the tracked point, in the original's unit; `None` exactly when
    /// failed.
    pub fitness: Option<f64>,
    /// DFS indices of the expressed modules, ascending, the root (0) first; empty only for a
    /// failed evaluation that ended before pruning (an engine panic).
    pub expressed: Vec<usize>,
    /// The genome's module count (expressed or not).
    pub genome_modules: usize,
    /// Whether the early-stop rule ended the episode.
    pub early_stopped: bool,
    /// Absolute simulated time of the end observation, s (22.0 with the paper's settings when
    /// not stopped early).
    pub stop_time: f64,
    /// Physics steps simulated. Not part of a stored result: an evaluation rebuilt from a store
    /// that does not record it has `None`.
    pub sim_steps: Option<u64>,
}

impl Evaluation {
    /// What differs between this result and `other`, one phrase per field ("… here, … there");
    /// empty when they are the same result bit for bit (floats compared by their bits). The
    /// status is compared by kind; `sim_steps` only when both record it (a stored result does
    /// not). `replay` reports these against a stored result, and the scheduler compares a
    /// re-dispatched job's two results with them.
    pub fn differences(&self, other: &Evaluation) -> Vec<String> {
        let Evaluation {
            status,
            fitness,
            expressed,
            genome_modules,
            early_stopped,
            stop_time,
            sim_steps,
        } = self;
        let mut out = Vec::new();
        if status.name() != other.status.name() {
            out.push(format!(
                "status {} stored, {} now",
                status.name(),
                other.status.name()
            ));
        }
        if fitness.map(f64::to_bits) != other.fitness.map(f64::to_bits) {
            out.push(format!(
                "fitness {fitness:?} stored, {:?} now",
                other.fitness
            ));
        }
        if *expressed != other.expressed {
            out.push(format!(
                "expressed modules {expressed:?} stored, {:?} now",
                other.expressed
            ));
        }
        if *genome_modules != other.genome_modules {
            out.push(format!(
                "{genome_modules} genome modules stored, {} now",
                other.genome_modules
            ));
        }
        if *early_stopped != other.early_stopped || stop_time.to_bits() != other.stop_time.to_bits()
        {
            out.push(format!(
                "stop at {stop_time} s (early {early_stopped}) stored, {} s (early {}) now",
                other.stop_time, other.early_stopped
            ));
        }
        if let (Some(mine), Some(theirs)) = (sim_steps, other.sim_steps)
            && *mine != theirs
        {
            out.push(format!("{mine} physics steps stored, {theirs} now"));
        }
        out
    }
}

/// Why a result cannot belong to the genome it answers (a worker that sends one is faulty: its
/// job is re-dispatched and it is quarantined).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Malformed {
    /// Ok without a finite, non-negative fitness, or failed with one.
    #[error("status {status} with fitness {fitness:?}")]
    Fitness {
        /// The status's name.
        status: &'static str,
        /// The fitness sent.
        fitness: Option<f64>,
    },
    /// The expressed modules are not an ascending list of the genome's indices starting at 0.
    #[error("expressed modules {expressed:?} do not fit a genome of {modules} modules")]
    Expressed {
        /// The indices sent.
        expressed: Vec<usize>,
        /// The genome's module count.
        modules: usize,
    },
    /// The module count is not the genome's.
    #[error("{sent} genome modules reported for a genome of {modules}")]
    Modules {
        /// The count sent.
        sent: usize,
        /// The genome's module count.
        modules: usize,
    },
    /// The stop time is not a number.
    #[error("non-finite stop time")]
    StopTime,
}

impl Evaluation {
    /// Checks that this result can belong to a genome of `modules` modules.
    pub fn check(&self, modules: usize) -> Result<(), Malformed> {
        let Evaluation {
            status,
            fitness,
            expressed,
            genome_modules,
            early_stopped: _,
            stop_time,
            sim_steps: _,
        } = self;
        match (status, fitness) {
            (Status::Ok, Some(f)) if f.is_finite() && *f >= 0.0 => {}
            (Status::Failed { .. }, None) => {}
            _ => {
                return Err(Malformed::Fitness {
                    status: status.name(),
                    fitness: *fitness,
                });
            }
        }
        if *genome_modules != modules {
            return Err(Malformed::Modules {
                sent: *genome_modules,
                modules,
            });
        }
        let ascending = expressed.windows(2).all(|w| w[0] < w[1]);
        // A failed evaluation may list none: an engine panic ends it before pruning is known.
        let none_of_a_failure = expressed.is_empty() && matches!(status, Status::Failed { .. });
        if !none_of_a_failure
            && (expressed.first() != Some(&0)
                || !ascending
                || expressed.iter().any(|&i| i >= modules))
        {
            return Err(Malformed::Expressed {
                expressed: expressed.clone(),
                modules,
            });
        }
        if !stop_time.is_finite() {
            return Err(Malformed::StopTime);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok() -> Evaluation {
        Evaluation {
            status: Status::Ok,
            fitness: Some(1.5),
            expressed: vec![0, 2],
            genome_modules: 3,
            early_stopped: false,
            stop_time: 22.0,
            sim_steps: Some(1100),
        }
    }

    #[test]
    fn well_formed_results_pass_and_each_defect_is_named() {
        assert_eq!(ok().check(3), Ok(()));
        let failed = Evaluation {
            status: Status::Failed {
                reason: "non-finite".into(),
            },
            fitness: None,
            ..ok()
        };
        assert_eq!(failed.check(3), Ok(()));
        // An engine panic is a failure with no pruning recorded: still a result.
        let panicked = Evaluation {
            expressed: Vec::new(),
            stop_time: 0.0,
            ..failed.clone()
        };
        assert_eq!(panicked.check(3), Ok(()));
        let cases = [
            (
                Evaluation {
                    fitness: None,
                    ..ok()
                },
                "status ok with fitness None",
            ),
            (
                Evaluation {
                    fitness: Some(-1.0),
                    ..ok()
                },
                "fitness Some(-1.0)",
            ),
            (
                Evaluation {
                    fitness: Some(1.0),
                    ..failed.clone()
                },
                "status failed",
            ),
            (
                Evaluation {
                    expressed: vec![1, 2],
                    ..ok()
                },
                "do not fit",
            ),
            (
                Evaluation {
                    expressed: Vec::new(),
                    ..ok()
                },
                "do not fit",
            ),
            (
                Evaluation {
                    expressed: vec![0, 2, 2],
                    ..ok()
                },
                "do not fit",
            ),
            (
                Evaluation {
                    expressed: vec![0, 3],
                    ..ok()
                },
                "do not fit",
            ),
            (
                Evaluation {
                    genome_modules: 4,
                    ..ok()
                },
                "4 genome modules",
            ),
            (
                Evaluation {
                    stop_time: f64::NAN,
                    ..ok()
                },
                "stop time",
            ),
        ];
        for (e, says) in cases {
            let why = e.check(3).unwrap_err().to_string();
            assert!(why.contains(says), "{why} should say {says}");
        }
    }
}
