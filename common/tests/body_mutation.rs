//! Body mutation against `docs/reference.md` §3: operator rates, P(genome unchanged), validity.

use modbots_common::body::{Body, InitialBody, MAX_MODULES};
use modbots_common::mutation::{BODY_WEIGHTS, mutate_body};
use modbots_common::presets::ControllerKind;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{Genome, MutationRates};
use proptest::prelude::*;

fn initial_sine(seed: u64, i: u64) -> Genome {
    Genome::random(
        ControllerKind::Sine,
        &InitialBody::default(),
        &mut Rng::new(seed, Stream::Initial { individual: i }),
    )
}

fn sine_body(g: Genome) -> Body<modbots_common::controller::sine::SineParams> {
    match g {
        Genome::Sine { body } => body,
        _ => unreachable!(),
    }
}

fn mutation_rng(seed: u64, i: u64) -> Rng {
    Rng::new(
        seed,
        Stream::Mutation {
            generation: 1,
            individual: i,
        },
    )
}

/// P(serialized genome unchanged) after one body mutation of an initial body: 0.780 at body rate
/// 0.32 and 0.833 at 0.24 (reference §3, derived by simulation), ± 0.01.
#[test]
fn probability_of_an_unchanged_genome() {
    for (rate, expected) in [(0.32, 0.780), (0.24, 0.833)] {
        let draws = 60_000;
        let mut unchanged = 0;
        for i in 0..draws {
            let g = initial_sine(5, i);
            let before = g.to_json();
            let mut body = sine_body(g);
            mutate_body(&mut body, rate, &mut mutation_rng(5, i));
            if (Genome::Sine { body }).to_json() == before {
                unchanged += 1;
            }
        }
        let p = f64::from(unchanged) / draws as f64;
        assert!(
            (p - expected).abs() < 0.01,
            "rate {rate}: P(unchanged) = {p}, reference {expected}"
        );
    }
}

/// Each operator fires at rate/n × weight per visited node, independently of the others.
#[test]
fn operator_trial_rates_match_the_weights() {
    let rate = 0.32;
    let (mut expected_trials, mut fired) = (0.0f64, [0u32; 4]);
    for i in 0..40_000 {
        let mut body = sine_body(initial_sine(9, i));
        let p = rate / body.len() as f64;
        let log = mutate_body(&mut body, rate, &mut mutation_rng(9, i));
        expected_trials += p * f64::from(log.visited);
        for (k, c) in [log.angle, log.remove, log.add, log.copy]
            .iter()
            .enumerate()
        {
            fired[k] += c.fired;
        }
        assert!(log.angle.applied == log.angle.fired);
        assert!(log.remove.applied <= log.remove.fired);
    }
    let w = BODY_WEIGHTS;
    for (k, weight) in [w.angle, w.remove, w.add, w.copy].into_iter().enumerate() {
        let mean = expected_trials * weight;
        // Poisson-binomial counts: 5 standard deviations.
        let tol = 5.0 * mean.sqrt();
        assert!(
            (f64::from(fired[k]) - mean).abs() < tol,
            "operator {k}: fired {} times, expected {mean:.0} ± {tol:.0}",
            fired[k]
        );
    }
}

/// The cap: a body at 50 modules never grows, and adds are refused rather than applied.
#[test]
fn the_module_cap_holds_under_heavy_mutation() {
    let mut body = sine_body(initial_sine(1, 0));
    let mut rng = mutation_rng(1, 0);
    let mut capped = 0;
    for _ in 0..400 {
        // A rate this high fires several operators per node per pass.
        let rate = 4.0 * body.len() as f64;
        let log = mutate_body(&mut body, rate, &mut rng);
        capped += log.capped;
        assert!(body.len() <= MAX_MODULES, "{} modules", body.len());
        assert!(!body.is_empty());
    }
    assert!(
        capped > 0,
        "the cap was never reached: the test did not test it"
    );
}

/// Expected attempts per individual and generation ≈ body rate (`docs/reference.md` §3).
#[test]
fn expected_attempts_are_about_the_body_rate() {
    let rate = 0.24;
    let draws = 40_000;
    let mut attempts = 0u32;
    for i in 0..draws {
        let mut body = sine_body(initial_sine(13, i));
        let log = mutate_body(&mut body, rate, &mut mutation_rng(13, i));
        attempts += log.angle.fired + log.remove.fired + log.add.fired + log.copy.fired;
    }
    let mean = f64::from(attempts) / draws as f64;
    assert!((mean - rate).abs() < 0.02, "mean attempts {mean}");
}

/// New modules inherit their parent's payload; copied subtrees carry their own. Payloads here
/// are the modules' original indices, so where each payload came from is visible.
#[test]
fn new_modules_inherit_their_parents_controller() {
    let (mut add_only, mut copy_only) = (0, 0);
    for i in 0..20_000 {
        let shape = InitialBody::default()
            .sample_shape(&mut Rng::new(21, Stream::Initial { individual: i }));
        let before = Body::from_tree(shape).map_locals(|k, ()| k);
        let mut body = before.clone();
        let log = mutate_body(&mut body, 2.0, &mut mutation_rng(21, i));
        let ids: Vec<usize> = body.modules().iter().map(|m| m.local).collect();
        assert!(
            ids.iter().all(|&id| id < before.len()),
            "a payload was invented"
        );
        assert_eq!(ids[0], 0, "the root keeps its payload");
        let parent_of = |c: usize| {
            body.modules()
                .iter()
                .position(|m| m.children.contains(&Some(c)))
        };
        let inherited = (1..body.len())
            .filter(|&c| ids[parent_of(c).unwrap()] == ids[c])
            .count();
        let (adds, copies, removes) = (log.add.applied, log.copy.applied, log.remove.applied);
        if copies == 0 {
            // Original payloads are unique, so a child with its parent's payload is a new leaf.
            assert_eq!(inherited as u32, adds, "sample {i}");
            add_only += 1;
        }
        if adds == 0 && removes == 0 && log.angle.applied == 0 && copies == 1 {
            // The one copied subtree and its original are identical, payloads included.
            let subtree = |root: usize| -> Vec<(usize, u16)> {
                let mut out = vec![];
                let mut stack = vec![root];
                while let Some(k) = stack.pop() {
                    out.push((ids[k], body.modules()[k].angle.degrees()));
                    stack.extend(body.modules()[k].children.iter().flatten());
                }
                out
            };
            for id in 0..before.len() {
                let copies: Vec<usize> = (0..body.len()).filter(|&k| ids[k] == id).collect();
                if copies.len() > 1 {
                    let first = subtree(copies[0]);
                    assert!(
                        copies.iter().all(|&k| subtree(k) == first),
                        "sample {i}: copy differs"
                    );
                }
            }
            copy_only += 1;
        }
    }
    assert!(add_only > 1000 && copy_only > 100, "{add_only} {copy_only}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any controller, seed and rates: the mutated genome is valid and round-trips through JSON.
    #[test]
    fn every_mutation_keeps_the_genome_valid(
        kind in prop::sample::select(ControllerKind::ALL.to_vec()),
        seed in any::<u64>(),
        body_rate in 0.0f64..3.0,
        control_rate in 0.0f64..1.5,
        rounds in 1usize..6,
    ) {
        let mut g = Genome::random(kind, &InitialBody::default(), &mut Rng::new(seed, Stream::Initial { individual: 0 }));
        let rates = MutationRates { body: body_rate, control: control_rate, sigma: MutationRates::paper(kind).sigma };
        for r in 0..rounds {
            let mut rng = Rng::new(seed, Stream::Mutation { generation: r as u64, individual: 0 });
            modbots_common::mutation::mutate(&mut g, &rates, &mut rng);
            let text = g.to_json();
            let back = Genome::from_json(&text);
            prop_assert!(back.is_ok(), "invalid after mutation: {}", back.unwrap_err());
            prop_assert_eq!(back.unwrap(), g.clone());
            prop_assert!(g.module_count() <= MAX_MODULES);
        }
    }
}
