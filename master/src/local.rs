//! In-process evaluation on local threads: the embedded default "local workers".
//!
//! Each genome is simulated by the worker library on one of `threads` threads; results come back
//! by position, so the order in which threads finish never matters.

use crate::stop::{Stop, Stopped};
use modbots_common::{EvalSettings, Genome};
use modbots_worker::episode::{Evaluation, evaluate};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Evaluates batches of genomes on local threads.
#[derive(Debug, Clone)]
pub struct LocalEvaluator {
    threads: usize,
    stop: Stop,
}

impl LocalEvaluator {
    /// An evaluator with `threads` threads (at least 1).
    pub fn new(threads: usize) -> Self {
        LocalEvaluator {
            threads: threads.max(1),
            stop: Stop::new(),
        }
    }

    /// The same evaluator, taking no new genome once `stop` is requested.
    pub fn with_stop(mut self, stop: Stop) -> Self {
        self.stop = stop;
        self
    }

    /// Evaluates every genome; `results[i]` belongs to `genomes[i]`. A requested stop ends it
    /// early (the episodes in flight finish) with `Stopped`.
    pub fn evaluate(
        &self,
        genomes: &[&Genome],
        settings: &EvalSettings,
    ) -> Result<Vec<Evaluation>, Stopped> {
        let next = AtomicUsize::new(0);
        let mut results: Vec<Option<Evaluation>> = vec![None; genomes.len()];
        std::thread::scope(|s| {
            let workers: Vec<_> = (0..self.threads.min(genomes.len()))
                .map(|_| {
                    s.spawn(|| {
                        let mut done = Vec::new();
                        loop {
                            if self.stop.requested() {
                                break done;
                            }
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let Some(g) = genomes.get(i) else { break done };
                            done.push((i, evaluate(g, settings)));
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
        results.into_iter().map(|r| r.ok_or(Stopped)).collect()
    }
}
