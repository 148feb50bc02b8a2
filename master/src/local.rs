//! In-process evaluation on local threads: the embedded default "local workers".
//!
//! Each genome is simulated by the worker library on one of `threads` threads; results come back
//! by position, so the order in which threads finish never matters.

use modbots_common::{EvalSettings, Genome};
use modbots_worker::episode::{Evaluation, evaluate};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Evaluates batches of genomes on local threads.
#[derive(Debug, Clone)]
pub struct LocalEvaluator {
    threads: usize,
}

impl LocalEvaluator {
    /// An evaluator with `threads` threads (at least 1).
    pub fn new(threads: usize) -> Self {
        LocalEvaluator {
            threads: threads.max(1),
        }
    }

    /// Evaluates every genome; `results[i]` belongs to `genomes[i]`.
    pub fn evaluate(&self, genomes: &[&Genome], settings: &EvalSettings) -> Vec<Evaluation> {
        let next = AtomicUsize::new(0);
        let mut results: Vec<Option<Evaluation>> = vec![None; genomes.len()];
        std::thread::scope(|s| {
            let workers: Vec<_> = (0..self.threads.min(genomes.len()))
                .map(|_| {
                    s.spawn(|| {
                        let mut done = Vec::new();
                        loop {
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
        results
            .into_iter()
            .map(|r| r.expect("every genome evaluated"))
            .collect()
    }
}
