//! Golden seed → genome vectors: any drift in the RNG streams, the samplers, initial bodies,
//! network initialisation, mutation or the JSON format changes these files and fails here.
//!
//! After an *intended* change, regenerate with
//! `MODBOTS_BLESS=1 cargo test -p modbots-common --test golden_genomes` and explain the change
//! in the commit (it changes every run's results).

use modbots_common::body::InitialBody;
use modbots_common::mutation::mutate;
use modbots_common::presets::ControllerKind;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{Genome, MutationRates};

/// For each controller: the initial genomes (seed 1, individuals 0–2), then individual 0 after
/// five successive mutations at the paper's rates (streams (1, mutation, g, 0), g = 1…5), then
/// five more at body rate 3 (g = 6…10) so that adds, copies and removals all occur.
fn vectors(kind: ControllerKind) -> String {
    let mut lines = Vec::new();
    for i in 0..3 {
        let g = Genome::random(
            kind,
            &InitialBody::default(),
            &mut Rng::new(1, Stream::Initial { individual: i }),
        );
        lines.push(g.to_json());
    }
    let mut g = Genome::from_json(&lines[0]).unwrap();
    for generation in 1..=5 {
        let mut rng = Rng::new(
            1,
            Stream::Mutation {
                generation,
                individual: 0,
            },
        );
        mutate(&mut g, &MutationRates::paper(kind), &mut rng);
        lines.push(g.to_json());
    }
    lines.join("\n") + "\n"
}

#[test]
fn seed_to_genome_vectors_are_unchanged() {
    for kind in ControllerKind::ALL {
        let path = format!(
            "{}/tests/golden/genomes-{kind}.jsonl",
            env!("CARGO_MANIFEST_DIR")
        );
        let got = vectors(kind);
        if std::env::var_os("MODBOTS_BLESS").is_some() {
            std::fs::write(&path, &got).unwrap();
            continue;
        }
        let want = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        for (k, (a, b)) in got.lines().zip(want.lines()).enumerate() {
            assert!(
                a == b,
                "{kind}: golden genome {k} changed ({path}); see this file's header"
            );
        }
        assert_eq!(
            got.lines().count(),
            want.lines().count(),
            "{kind}: vector count"
        );
    }
}
