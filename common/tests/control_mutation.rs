//! Control mutation against neat-python 0.92's measured behaviour and the expected loads of
//! `docs/reference.md` §4.6.

use modbots_common::body::InitialBody;
use modbots_common::controller::neat_genome::{NeatConfig, NeatRates, Network};
use modbots_common::mutation::{MutationLog, mutate_control};
use modbots_common::presets::ControllerKind;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{Genome, MutationRates};
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap, HashSet};

#[derive(Deserialize)]
struct Rates {
    sets: Vec<Set>,
}

#[derive(Deserialize)]
struct Set {
    kind: String,
    r: f64,
    n: usize,
    stats: BTreeMap<String, Moments>,
}

#[derive(Deserialize)]
struct Moments {
    mean: f64,
    var: f64,
}

/// The before/after diff of `tests/golden/neat092/README.md`, exactly.
fn diff(before: &Network, after: &Network) -> BTreeMap<&'static str, f64> {
    let nodes = |n: &Network| {
        n.nodes
            .iter()
            .map(|g| (g.key, g.clone()))
            .collect::<HashMap<_, _>>()
    };
    let conns = |n: &Network| {
        n.connections
            .iter()
            .map(|c| ((c.source, c.target), c.clone()))
            .collect::<HashMap<_, _>>()
    };
    let (nb, na, cb, ca) = (nodes(before), nodes(after), conns(before), conns(after));
    let kb: HashSet<_> = nb.keys().collect();
    let ka: HashSet<_> = na.keys().collect();
    let pb: HashSet<_> = cb.keys().collect();
    let pa: HashSet<_> = ca.keys().collect();
    let both_n: Vec<_> = kb.intersection(&ka).map(|k| (&nb[*k], &na[*k])).collect();
    let both_c: Vec<_> = pb.intersection(&pa).map(|k| (&cb[*k], &ca[*k])).collect();
    let count = |it: &mut dyn Iterator<Item = bool>| it.filter(|&b| b).count() as f64;
    BTreeMap::from([
        ("nodes_added", ka.difference(&kb).count() as f64),
        ("nodes_deleted", kb.difference(&ka).count() as f64),
        ("connections_added", pa.difference(&pb).count() as f64),
        ("connections_deleted", pb.difference(&pa).count() as f64),
        (
            "weight_changed",
            count(&mut both_c.iter().map(|(b, a)| b.weight != a.weight)),
        ),
        (
            "enabled_changed",
            count(&mut both_c.iter().map(|(b, a)| b.enabled != a.enabled)),
        ),
        (
            "bias_changed",
            count(&mut both_n.iter().map(|(b, a)| b.bias != a.bias)),
        ),
        (
            "response_changed",
            count(&mut both_n.iter().map(|(b, a)| b.response != a.response)),
        ),
        (
            "activation_changed",
            count(&mut both_n.iter().map(|(b, a)| b.activation != a.activation)),
        ),
        (
            "aggregation_changed",
            count(&mut both_n.iter().map(|(b, a)| b.aggregation != a.aggregation)),
        ),
        ("connections_before", before.connections.len() as f64),
        ("nodes_before", before.nodes.len() as f64),
    ])
}

/// For every statistic neat-python 0.92 was measured on (fresh networks, one `mutate` at scale
/// r), modbots' mean agrees within 4.5 combined standard errors.
#[test]
fn network_mutation_matches_neat_python_092() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/golden/neat092/mutation_rates.json"
    );
    let golden: Rates = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(golden.sets.len(), 4);
    for set in &golden.sets {
        let config = match set.kind.as_str() {
            "3to1" => NeatConfig::THREE_TO_ONE,
            "45to15" => NeatConfig::FORTY_FIVE_TO_FIFTEEN,
            k => panic!("unknown kind {k}"),
        };
        let rates = NeatRates::scaled(set.r, 0.2);
        let mut sums: BTreeMap<&str, (f64, f64)> = BTreeMap::new();
        for i in 0..set.n as u64 {
            let mut rng = Rng::new(77, Stream::Initial { individual: i });
            let before = config.random_network(&mut rng);
            let mut after = before.clone();
            after.mutate(&config, &rates, &mut rng);
            for (name, v) in diff(&before, &after) {
                let e = sums.entry(name).or_default();
                e.0 += v;
                e.1 += v * v;
            }
        }
        let n = set.n as f64;
        for (name, (s, s2)) in sums {
            let want = &set.stats[name];
            let mean = s / n;
            let var = (s2 - s * s / n) / (n - 1.0);
            let se = ((var + want.var) / n).sqrt();
            assert!(
                (mean - want.mean).abs() <= 4.5 * se + 1e-12,
                "{} r={} {name}: modbots {mean:.5}, neat-python {:.5} (se {se:.5})",
                set.kind,
                set.r,
                want.mean
            );
        }
    }
}

/// A random genome of `kind` with exactly `n` modules.
fn genome_with(kind: ControllerKind, n: usize, from: u64) -> Genome {
    (from..)
        .map(|i| {
            Genome::random(
                kind,
                &InitialBody::default(),
                &mut Rng::new(3, Stream::Initial { individual: i }),
            )
        })
        .find(|g| g.module_count() == n)
        .unwrap()
}

/// Mean of a statistic of the control-mutation log over `draws` mutations of 6-module genomes.
fn mean_log(kind: ControllerKind, draws: u64, stat: impl Fn(&MutationLog) -> f64) -> f64 {
    let rates = MutationRates::paper(kind);
    let mut total = 0.0;
    for i in 0..draws {
        let mut g = genome_with(kind, 6, i * 50);
        let mut log = MutationLog::default();
        let mut rng = Rng::new(
            4,
            Stream::Mutation {
                generation: 1,
                individual: i,
            },
        );
        mutate_control(&mut g, &rates, &mut rng, &mut log);
        total += stat(&log);
    }
    total / draws as f64
}

fn close(what: &str, got: f64, want: f64, tol: f64) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: {got:.4}, expected {want:.4} ± {tol}"
    );
}

/// `docs/reference.md` §4.6, for a 6-module body at the paper's rates.
#[test]
fn expected_control_mutation_load_of_section_4_6() {
    // Sine: p = 0.64/6 per parameter of the 5 non-root modules: 15 × 0.1067 = 1.6.
    let sine = mean_log(ControllerKind::Sine, 4000, |l| {
        f64::from(l.sine.amplitude + l.sine.phase + l.sine.offset)
    });
    close("sine perturbations", sine, 1.6, 0.06);

    // Decentralized: r = 0.48/6 = 0.08 per non-root network: 16 × 0.8 × 0.08 ≈ 1.02 weight
    // perturbations each (5 networks ≈ 5.1), each structural op 0.2 × 0.08 = 0.016 per network.
    let per_net = |f: fn(&MutationLog) -> u32| {
        move |l: &MutationLog| f64::from(f(l)) / f64::from(l.networks_mutated)
    };
    let dec_w = mean_log(
        ControllerKind::Decentralized,
        3000,
        per_net(|l| l.neat.weight_perturb),
    );
    close(
        "decentralized weight perturbations per network",
        dec_w,
        1.024,
        0.04,
    );
    let dec_s = mean_log(
        ControllerKind::Decentralized,
        3000,
        per_net(|l| l.neat.add_node),
    );
    close("decentralized add-node per network", dec_s, 0.016, 0.006);
    let nets = mean_log(ControllerKind::Decentralized, 200, |l| {
        f64::from(l.networks_mutated)
    });
    close("decentralized networks mutated", nets, 5.0, 0.0);

    // Copy: switches 6 × 0.08 = 0.48; r = 0.08 per used clone: ≈ 1.0 weight perturbation each.
    let sw = mean_log(ControllerKind::Copy, 4000, |l| f64::from(l.clone_switches));
    close("copy clone switches", sw, 0.48, 0.04);
    let cw = mean_log(
        ControllerKind::Copy,
        4000,
        per_net(|l| l.neat.weight_perturb),
    );
    close("copy weight perturbations per used clone", cw, 1.024, 0.05);

    // Centralized: r = 0.16 on 687 connections and 60 nodes.
    let w = mean_log(ControllerKind::Centralized, 300, |l| {
        f64::from(l.neat.weight_perturb)
    });
    close(
        "centralized weight perturbations",
        w,
        687.0 * 0.8 * 0.16,
        1.5,
    );
    let wr = mean_log(ControllerKind::Centralized, 300, |l| {
        f64::from(l.neat.weight_replace)
    });
    close("centralized weight redraws", wr, 687.0 * 0.1 * 0.16, 0.6);
    let b = mean_log(ControllerKind::Centralized, 300, |l| {
        f64::from(l.neat.bias_perturb)
    });
    close("centralized bias perturbations", b, 60.0 * 0.8 * 0.16, 0.5);
    let s = mean_log(ControllerKind::Centralized, 3000, |l| {
        f64::from(l.neat.delete_connection)
    });
    close("centralized delete-connection", s, 0.032, 0.011);
}

/// Sine and decentralized never touch the root's controller; copy's unused clone stays frozen.
#[test]
fn root_and_unused_clone_are_not_mutated() {
    let mut unused = 0;
    for i in 0..300 {
        let mut rng = Rng::new(6, Stream::Initial { individual: i });
        for kind in [ControllerKind::Sine, ControllerKind::Decentralized] {
            let mut g = Genome::random(kind, &InitialBody::default(), &mut rng);
            let before = g.clone();
            let rates = MutationRates {
                body: 0.0,
                control: 5.0,
                sigma: 0.5,
            };
            mutate_control(&mut g, &rates, &mut rng, &mut MutationLog::default());
            match (&before, &g) {
                (Genome::Sine { body: a }, Genome::Sine { body: b }) => {
                    assert_eq!(a.modules()[0].local, b.modules()[0].local);
                }
                (Genome::Decentralized { body: a }, Genome::Decentralized { body: b }) => {
                    assert_eq!(a.modules()[0].local, b.modules()[0].local);
                }
                _ => unreachable!(),
            }
        }
        let mut g = Genome::random(ControllerKind::Copy, &InitialBody::default(), &mut rng);
        let Genome::Copy { clones: before, .. } = g.clone() else {
            unreachable!()
        };
        let rates = MutationRates {
            body: 0.0,
            control: 0.3,
            sigma: 0.2,
        };
        let mut log = MutationLog::default();
        mutate_control(&mut g, &rates, &mut rng, &mut log);
        let Genome::Copy { body, clones } = &g else {
            unreachable!()
        };
        let used: HashSet<u8> = body.modules().iter().map(|m| m.local).collect();
        assert_eq!(log.networks_mutated as usize, used.len());
        for index in 0..2u8 {
            if !used.contains(&index) {
                assert_eq!(
                    clones[usize::from(index)],
                    before[usize::from(index)],
                    "unused clone {index} changed"
                );
                unused += 1;
            }
        }
    }
    assert!(
        unused > 20,
        "the unused-clone case was exercised only {unused} times"
    );
}
