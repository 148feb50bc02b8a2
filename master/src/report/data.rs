//! What a report needs of each stored run, read once: the best-so-far fitness series, the
//! expressed size of the best-so-far individual over time (Fig. 8), the generations at which the
//! Fig. 10 walk counts a beneficial morphology change, and the run's best individual.
//!
//! Only each generation's best row is read, so a report over hundreds of 500-generation runs
//! decodes one genome per generation rather than fifty.

use crate::store::{IndividualRow, RunStore, STORE_FILE, StoredRun};
use anyhow::Context;
use modbots_common::Genome;
use modbots_common::body::SLOTS;
use modbots_common::experiment::ExperimentConfig;
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// One run as the report sees it.
pub(crate) struct RunData {
    pub(crate) dir: PathBuf,
    pub(crate) config: ExperimentConfig,
    pub(crate) last: u64,
    pub(crate) finished: bool,
    /// Best-so-far fitness F(g), g = 0..=last.
    pub(crate) best_so_far: Vec<Option<f64>>,
    /// Expressed modules of the best-so-far individual at each generation (Fig. 8).
    pub(crate) best_so_far_expressed: Vec<Option<usize>>,
    /// Expressed modules of the run's best individual: the generation best at the first
    /// generation that reached the run's maximum.
    pub(crate) best_expressed: Option<usize>,
    /// Generations (1..=last) at which the Fig. 10 walk counts a morphology change.
    pub(crate) changes: Vec<u64>,
    /// What the run cost, over generations 0..=last.
    pub(crate) work: Work,
}

/// What a run cost: its evaluations, and how many of them were simulated, reused, stopped
/// early or failed. Two model versions can evolve differently, and these say by how much
/// the work differs, beside the fitness.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Work {
    /// Individuals evaluated.
    pub(crate) evaluations: u64,
    /// Of those, fitnesses reused from an identical genome (not simulated).
    pub(crate) cache_hits: u64,
    /// Simulated episodes that stopped early.
    pub(crate) early_stops: u64,
    /// Evaluations that failed (no fitness).
    pub(crate) failures: u64,
}

impl Work {
    /// The episodes simulated.
    pub(crate) fn simulated(&self) -> u64 {
        self.evaluations - self.cache_hits
    }

    /// The sum of `runs`' work.
    pub(crate) fn total<'a>(runs: impl IntoIterator<Item = &'a RunData>) -> Work {
        runs.into_iter().fold(Work::default(), |a, r| Work {
            evaluations: a.evaluations + r.work.evaluations,
            cache_hits: a.cache_hits + r.work.cache_hits,
            early_stops: a.early_stops + r.work.early_stops,
            failures: a.failures + r.work.failures,
        })
    }
}

/// The expressed body as the Fig. 10 comparison sees it: modules in breadth-first order, each
/// with its angle gene and the slots its expressed children occupy. Two bodies "differ" when
/// these sequences differ, which covers a different module count too. The root's angle gene is
/// left out (recorded as 0): the root's pose is fixed at assembly whatever its gene says, so a
/// mutation of that gene alone changes nothing about the body (`docs/reference.md` §7, and the
/// original's defect 12 in §8).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Morphology(Vec<(u16, [bool; SLOTS])>);

impl Morphology {
    /// The expressed morphology of a stored individual.
    pub(crate) fn of(row: &IndividualRow) -> anyhow::Result<Morphology> {
        let genome = Genome::from_json(&row.genome).with_context(|| {
            format!(
                "genome of generation {} individual {}",
                row.generation, row.index
            )
        })?;
        let expressed: HashSet<usize> = row.evaluation.expressed.iter().copied().collect();
        let body = genome.shape();
        let modules = body.modules();
        let mut out = Vec::new();
        let mut queue = std::collections::VecDeque::new();
        if expressed.contains(&0) {
            queue.push_back(0);
        }
        while let Some(m) = queue.pop_front() {
            let mut occupied = [false; SLOTS];
            for (slot, child) in modules[m].children.iter().enumerate() {
                if let Some(c) = child
                    && expressed.contains(c)
                {
                    occupied[slot] = true;
                    queue.push_back(*c);
                }
            }
            let angle = if m == 0 {
                0
            } else {
                modules[m].angle.degrees()
            };
            out.push((angle, occupied));
        }
        Ok(Morphology(out))
    }
}

/// The Fig. 10 walk (`docs/reference.md` §7): keep a reference R, starting as generation 0's best; for
/// g = 1..=last, whenever the generation best is at least as fit as R, count a change if its
/// expressed morphology differs from R's, and make it the new R. Returns the generations with
/// a change. A generation whose evaluations all failed has no best and is skipped.
pub(crate) fn morphology_changes(bests: &[Option<(f64, Morphology)>]) -> Vec<u64> {
    let mut changes = Vec::new();
    let mut reference: Option<&(f64, Morphology)> = bests.first().and_then(Option::as_ref);
    for (g, best) in bests.iter().enumerate().skip(1) {
        let Some(best) = best else { continue };
        match reference {
            Some(r) if best.0 < r.0 => {}
            Some(r) => {
                if best.1 != r.1 {
                    changes.push(g as u64);
                }
                reference = Some(best);
            }
            None => reference = Some(best),
        }
    }
    changes
}

/// Reads one run directory.
pub(crate) fn read_run(dir: &Path) -> anyhow::Result<RunData> {
    let store = RunStore::open_read_only(&dir.join(STORE_FILE))?;
    let StoredRun {
        config,
        last_generation: last,
        finished,
    } = store
        .stored_run()
        .with_context(|| dir.display().to_string())?
        .with_context(|| format!("{} has no committed generation", dir.display()))?;
    let mut best_so_far = Vec::new();
    let mut best_so_far_expressed = Vec::new();
    let mut bests = Vec::new();
    // The best so far replaces its predecessor only when strictly fitter, as the store's.
    let mut champion: Option<(f64, usize)> = None;
    let mut work = Work {
        early_stops: store.early_stops(last)?,
        ..Work::default()
    };
    for g in 0..=last {
        let stats = store
            .generation(g)?
            .with_context(|| format!("{}: generation {g} is missing", dir.display()))?;
        work.evaluations += stats.evaluations as u64;
        work.cache_hits += stats.cache_hits as u64;
        work.failures += stats.failures as u64;
        best_so_far.push(stats.best_so_far.map(|b| b.fitness));
        let best = store.generation_best(g)?;
        if let Some(b) = &best {
            let f = b.fitness().expect("generation_best has a fitness");
            if champion.is_none_or(|(c, _)| f > c) {
                champion = Some((f, b.evaluation.expressed.len()));
            }
        }
        best_so_far_expressed.push(champion.map(|c| c.1));
        bests.push(match best {
            Some(b) => Some((
                b.fitness().expect("generation_best has a fitness"),
                Morphology::of(&b).with_context(|| dir.display().to_string())?,
            )),
            None => None,
        });
    }
    // The walk above and the stored series must agree; a difference means a damaged store.
    let walked: Vec<Option<f64>> = {
        let mut best: Option<f64> = None;
        bests
            .iter()
            .map(|b| {
                if let Some((f, _)) = b
                    && best.is_none_or(|c| *f > c)
                {
                    best = Some(*f);
                }
                best
            })
            .collect()
    };
    anyhow::ensure!(
        walked == best_so_far,
        "{}: the stored best-so-far series disagrees with the stored individuals",
        dir.display()
    );
    Ok(RunData {
        dir: dir.to_path_buf(),
        config,
        last,
        finished,
        best_so_far,
        best_expressed: best_so_far_expressed.last().copied().flatten(),
        best_so_far_expressed,
        changes: morphology_changes(&bests),
        work,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body(n: usize) -> Morphology {
        Morphology(vec![(0, [false; SLOTS]); n])
    }

    #[test]
    fn the_walk_counts_changes_only_for_bests_at_least_as_fit_as_the_reference() {
        let bests = vec![
            Some((1.0, body(2))),
            Some((0.5, body(3))), // worse: ignored, R stays the 2-module body
            Some((1.0, body(2))), // as fit, same body: R moves, no change
            Some((1.0, body(4))), // as fit, different body: a change
            None,                 // all failed: skipped
            Some((2.0, body(4))), // fitter, same body: no change
            Some((3.0, Morphology(vec![(90, [false; SLOTS]); 4]))), // an angle differs
        ];
        assert_eq!(morphology_changes(&bests), vec![3, 6]);
    }

    #[test]
    fn occupied_slots_distinguish_bodies_of_equal_size() {
        let a = Morphology(vec![(0, [true, false, false]), (0, [false; SLOTS])]);
        let b = Morphology(vec![(0, [false, true, false]), (0, [false; SLOTS])]);
        let bests = vec![Some((1.0, a)), Some((1.0, b))];
        assert_eq!(morphology_changes(&bests), vec![1]);
    }

    /// A stored individual of a genome given as JSON, every module expressed.
    fn row(genome: &serde_json::Value) -> IndividualRow {
        let g = Genome::from_json(&genome.to_string()).unwrap();
        let n = g.module_count();
        IndividualRow {
            generation: 1,
            index: 0,
            genome: genome.to_string(),
            evaluation: modbots_common::Evaluation {
                status: modbots_common::Status::Ok,
                fitness: Some(1.0),
                expressed: (0..n).collect(),
                genome_modules: n,
                early_stopped: false,
                stop_time: 22.0,
                sim_steps: None,
            },
            parent: None,
            mutations: None,
            cached: false,
        }
    }

    #[test]
    fn the_root_angle_gene_alone_is_not_a_morphology_change() {
        use modbots_common::rng::{Rng, Stream};
        let g = Genome::random(
            modbots_common::ControllerKind::Sine,
            &Default::default(),
            &mut Rng::new(4, Stream::Initial { individual: 0 }),
        );
        let base = g.to_json_value();
        let with_angle = |module: usize, degrees: u64| {
            let mut v = base.clone();
            let a = &mut v["body"]["modules"][module]["angle"];
            *a = serde_json::json!((a.as_u64().unwrap() + degrees) % 360);
            v
        };
        let reference = Morphology::of(&row(&base)).unwrap();
        // Only the root's angle differs: the same body, so no change is counted.
        let root_turned = Morphology::of(&row(&with_angle(0, 90))).unwrap();
        assert_eq!(root_turned, reference);
        let bests = vec![Some((1.0, reference.clone())), Some((1.0, root_turned))];
        assert_eq!(morphology_changes(&bests), Vec::<u64>::new());
        // Another module's angle is a different body.
        let child_turned = Morphology::of(&row(&with_angle(1, 90))).unwrap();
        assert_ne!(child_turned, reference);
        let bests = vec![Some((1.0, reference)), Some((1.0, child_turned))];
        assert_eq!(morphology_changes(&bests), vec![1]);
    }
}
