//! A model variant (`modbots-worker eval --module-friction`, `docs/engines.md`): the model's own
//! friction gives the model's results bit for bit, and a friction 1 % higher moves them.

use modbots_common::body::InitialBody;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{ControllerKind, EvalSettings, Genome};
use modbots_worker::episode::{Probes, evaluate, evaluate_with};
use modbots_worker::model::{MODULE_FRICTION, Variant};

fn genome(k: u64) -> Genome {
    let mut rng = Rng::new(1, Stream::Initial { individual: k });
    Genome::random(ControllerKind::Sine, &InitialBody::default(), &mut rng)
}

#[test]
fn the_model_s_friction_is_the_model_and_one_percent_more_moves_results() {
    let settings = EvalSettings {
        early_stop: false,
        ..EvalSettings::default()
    };
    let with = |g: &Genome, module_friction: f32| {
        evaluate_with(
            g,
            &settings,
            Probes {
                variant: Variant {
                    module_friction,
                    ..Variant::MODEL
                },
                ..Probes::default()
            },
        )
    };
    assert_eq!(Variant::default(), Variant::MODEL);
    let mut moved = 0;
    for k in 0..6 {
        let g = genome(k);
        let model = evaluate(&g, &settings);
        let same = with(&g, MODULE_FRICTION);
        assert!(
            model.differences(&same).is_empty(),
            "genome {k}: {:?}",
            model.differences(&same)
        );
        if with(&g, MODULE_FRICTION * 1.01).fitness != model.fitness {
            moved += 1;
        }
    }
    assert!(
        moved >= 5,
        "a 1 % friction change moved only {moved} of 6 fitnesses"
    );
}
