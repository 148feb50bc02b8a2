//! The generational GA (`docs/reference.md` §5): tournaments with replacement, variation by control then body
//! mutation, no crossover, no elitism. Pure functions of the population and the seed.

use modbots_common::Genome;
use modbots_common::experiment::ExperimentConfig;
use modbots_common::mutation::{MutationLog, mutate};
use modbots_common::rng::{Rng, Stream};

use crate::store::FitnessStats;

/// The initial population: genome i from stream (seed, initial, i).
pub fn initial_population(config: &ExperimentConfig) -> Vec<Genome> {
    (0..config.population as u64)
        .map(|i| {
            Genome::random(
                config.controller,
                &config.initial_body,
                &mut Rng::new(config.seed, Stream::Initial { individual: i }),
            )
        })
        .collect()
}

/// Whether fitness `a` beats `b`: a failed evaluation (None) ranks below every real fitness.
fn beats(a: Option<f64>, b: Option<f64>) -> bool {
    match (a, b) {
        (Some(x), Some(y)) => x > y,
        (Some(_), None) => true,
        (None, _) => false,
    }
}

/// `count` tournaments of `size` aspirants drawn uniformly with replacement; the highest
/// fitness wins, the earliest-drawn aspirant on a tie. Returns the winners' indices.
pub fn select_parents(
    fitness: &[Option<f64>],
    size: usize,
    count: usize,
    rng: &mut Rng,
) -> Vec<usize> {
    (0..count)
        .map(|_| {
            let mut best = rng.below(fitness.len());
            for _ in 1..size {
                let a = rng.below(fitness.len());
                if beats(fitness[a], fitness[best]) {
                    best = a;
                }
            }
            best
        })
        .collect()
}

/// One offspring generation `generation` (≥ 1) from the previous population: the parents, and
/// each child's genome with its mutation log. Child i uses stream (seed, mutation, generation, i);
/// the tournaments use (seed, selection, generation − 1).
pub fn offspring(
    config: &ExperimentConfig,
    generation: u64,
    parents_genomes: &[Genome],
    parents_fitness: &[Option<f64>],
) -> Vec<(usize, Genome, MutationLog)> {
    let mut sel = Rng::new(
        config.seed,
        Stream::Selection {
            generation: generation - 1,
        },
    );
    let parents = select_parents(
        parents_fitness,
        config.tournament,
        config.population,
        &mut sel,
    );
    parents
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            let mut child = parents_genomes[p].clone();
            let mut rng = Rng::new(
                config.seed,
                Stream::Mutation {
                    generation,
                    individual: i as u64,
                },
            );
            let log = mutate(&mut child, &config.rates, &mut rng);
            (p, child, log)
        })
        .collect()
}

/// Max, mean, median and min of the real fitnesses (failed ones left out), or None if none.
pub fn fitness_stats(fitness: &[Option<f64>]) -> Option<FitnessStats> {
    let mut v: Vec<f64> = fitness.iter().flatten().copied().collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    };
    let mean = v.iter().sum::<f64>() / n as f64;
    Some(FitnessStats {
        max: v[n - 1],
        mean,
        median,
        min: v[0],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Replays the tournament draws by hand: every winner is the first-drawn aspirant among
    /// those with the highest fitness, and a failed individual loses to any real fitness.
    #[test]
    fn tournaments_pick_the_first_drawn_best_and_rank_failures_last() {
        let f = [Some(1.0), None, Some(3.0), Some(3.0), Some(2.0)];
        let winners = select_parents(
            &f,
            4,
            3000,
            &mut Rng::new(1, Stream::Selection { generation: 0 }),
        );
        let mut replay = Rng::new(1, Stream::Selection { generation: 0 });
        let rank = |i: usize| f[i].unwrap_or(f64::NEG_INFINITY);
        for &w in &winners {
            let drawn: Vec<usize> = (0..4).map(|_| replay.below(f.len())).collect();
            let best = drawn
                .iter()
                .map(|&i| rank(i))
                .fold(f64::NEG_INFINITY, f64::max);
            let first_best = *drawn.iter().find(|&&i| rank(i) == best).unwrap();
            assert_eq!(w, first_best, "aspirants {drawn:?}");
        }
        // Both orders of the tie occur, so the rule was exercised.
        assert!(winners.contains(&2) && winners.contains(&3));
    }

    #[test]
    fn statistics_leave_failures_out() {
        let stats = |max, mean, median, min| {
            Some(FitnessStats {
                max,
                mean,
                median,
                min,
            })
        };
        assert_eq!(
            fitness_stats(&[Some(1.0), None, Some(3.0), Some(2.0)]),
            stats(3.0, 2.0, 2.0, 1.0)
        );
        assert_eq!(
            fitness_stats(&[Some(1.0), Some(4.0)]),
            stats(4.0, 2.5, 2.5, 1.0)
        );
        assert_eq!(fitness_stats(&[None]), None);
    }
}
