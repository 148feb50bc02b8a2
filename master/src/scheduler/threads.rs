//! In-process evaluation on local threads (`modbots run --threads N`), through the worker
//! library.
//!
//! Each genome is simulated on one of `threads` threads that take the next genome themselves;
//! results come back by position, so the order in which threads finish never matters.

use super::{Candidate, Evaluate};
use crate::stop::{Stop, Stopped};
use modbots_common::{EvalSettings, Evaluation};
use modbots_worker::episode::evaluate;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Evaluates batches of genomes on local threads.
#[derive(Debug, Clone)]
pub struct Threads {
    threads: usize,
}

impl Threads {
    /// An evaluator with `threads` threads (at least 1).
    pub fn new(threads: usize) -> Self {
        Threads {
            threads: threads.max(1),
        }
    }
}

impl Evaluate for Threads {
    fn evaluate(
        &self,
        genomes: &[Candidate<'_>],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let next = AtomicUsize::new(0);
        let mut results: Vec<Option<Evaluation>> = vec![None; genomes.len()];
        std::thread::scope(|s| {
            let workers: Vec<_> = (0..self.threads.min(genomes.len()))
                .map(|_| {
                    s.spawn(|| {
                        let mut done = Vec::new();
                        loop {
                            if stop.requested() {
                                break done;
                            }
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let Some(g) = genomes.get(i) else { break done };
                            done.push((i, evaluate(g.genome, settings)));
                        }
                    })
                })
                .collect();
            for w in workers {
                for (i, r) in w.join().expect("evaluation thread panicked") {
                    results[i] = Some(r);
                }
            }
        });
        results
            .into_iter()
            .map(|r| r.ok_or_else(|| Stopped.into()))
            .collect()
    }

    fn describe(&self) -> String {
        format!("{} in-process threads", self.threads)
    }
}
