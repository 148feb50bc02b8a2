//! 1,000 random initial genomes of each controller evaluate to `ok` with a finite fitness.

use modbots_common::body::InitialBody;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{ControllerKind, EvalSettings, Genome};
use modbots_worker::episode::{Status, evaluate};

#[test]
fn a_thousand_random_genomes_of_each_controller_evaluate_ok() {
    let settings = EvalSettings::default();
    for kind in ControllerKind::ALL {
        let genomes: Vec<Genome> = (0..1000)
            .map(|i| {
                Genome::random(
                    kind,
                    &InitialBody::default(),
                    &mut Rng::new(2026, Stream::Initial { individual: i }),
                )
            })
            .collect();
        // Two threads: the machine has two cores.
        let results: Vec<_> = std::thread::scope(|s| {
            let halves: Vec<_> = genomes
                .chunks(genomes.len() / 2)
                .map(|chunk| {
                    s.spawn(|| {
                        chunk
                            .iter()
                            .map(|g| evaluate(g, &settings))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            halves.into_iter().flat_map(|h| h.join().unwrap()).collect()
        });
        for (i, r) in results.iter().enumerate() {
            assert_eq!(r.status, Status::Ok, "{kind} genome {i}");
            let f = r.fitness.unwrap();
            assert!(f.is_finite() && f >= 0.0, "{kind} genome {i}: fitness {f}");
            assert!(r.expressed.first() == Some(&0));
        }
        let mean = results.iter().map(|r| r.fitness.unwrap()).sum::<f64>() / 1000.0;
        eprintln!("{kind}: 1000 ok, mean fitness {mean:.3}");
    }
}
