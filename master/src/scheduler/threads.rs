//! In-process evaluation on local threads (`modbots run --threads N`), through the worker
//! library.
//!
//! Each genome is simulated on one of `threads` threads that take the next genome themselves;
//! results come back by position, so the order in which threads finish never matters.

use super::{Candidate, Evaluate};
use crate::stop::{Stop, Stopped};
use modbots_common::{EvalSettings, Evaluation, Genome};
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

    /// Evaluates `genomes` with `settings`; `results[i]` belongs to `genomes[i]`. The
    /// [`Evaluate`] contract's wire bytes are not needed here, so callers holding only genomes
    /// (the Python package) need not encode them.
    pub fn evaluate_genomes(
        &self,
        genomes: &[&Genome],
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
            .map(|r| r.ok_or_else(|| Stopped.into()))
            .collect()
    }
}

impl Evaluate for Threads {
    fn evaluate(
        &self,
        genomes: &[Candidate<'_>],
        settings: &EvalSettings,
        stop: &Stop,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let genomes: Vec<&Genome> = genomes.iter().map(|c| c.genome).collect();
        self.evaluate_genomes(&genomes, settings, stop)
    }

    fn describe(&self) -> String {
        format!("{} in-process threads", self.threads)
    }
}
