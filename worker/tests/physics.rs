//! The rapier model: resting height, hinge drive, limits, drift, angular-speed cap, health
//! guard, passive robots and determinism. Everything runs on the same model `eval` uses; the
//! joint and rest bounds hold every model version this build simulates (version 1's solver,
//! `Solver::VERSION_1`, as well as the model's) to the same bounds.

use modbots_common::body::{Angle, Body, TreeNode};
use modbots_common::controller::sine::SineParams;
use modbots_common::{EvalSettings, Genome};
use modbots_worker::episode::{
    Accuracy, Fault, Probes, Status, evaluate, evaluate_variant, evaluate_with,
};
use modbots_worker::layout::Layout;
use modbots_worker::model::{Robot, Solver, Variant};
use modbots_worker::prune;
use rapier3d::prelude::*;

fn sine_genome(tree: TreeNode<()>, params: impl Fn(usize) -> SineParams) -> Genome {
    Genome::Sine {
        body: Body::from_tree(tree).map_locals(|i, ()| params(i)),
    }
}

fn still(_: usize) -> SineParams {
    SineParams {
        amplitude: 0.0,
        phase: 0.0,
        offset: 0.0,
    }
}

fn chain(n: usize, slot: usize, angle: Angle) -> TreeNode<()> {
    let mut node = TreeNode::leaf(angle, ());
    for _ in 1..n {
        let mut parent = TreeNode::leaf(angle, ());
        parent.children[slot] = Some(Box::new(node));
        node = parent;
    }
    node
}

fn no_early_stop() -> EvalSettings {
    EvalSettings {
        early_stop: false,
        ..EvalSettings::default()
    }
}

/// A lone module falls from spawn and rests on its face plates: their lowest point is 0.275
/// below the hinge, so the tracked point settles at y = −3 + 0.275.
#[test]
fn a_dropped_module_rests_at_the_height_its_geometry_implies() {
    let g = sine_genome(TreeNode::leaf(Angle::D0, ()), still);
    let mut trace = Vec::new();
    let r = evaluate_with(
        &g,
        &no_early_stop(),
        Probes {
            trace: Some(&mut trace),
            ..Probes::default()
        },
    );
    assert_eq!(r.status, Status::Ok);
    let last = trace.last().unwrap();
    assert!(
        (last.root[1] - (-3.0 + 0.275)).abs() < 0.01,
        "rests at y = {}",
        last.root[1]
    );
    // It came down about 2.7 units during the settle, and stays put.
    let at_settle_end = trace.iter().find(|row| row.step == 1).unwrap();
    assert!((at_settle_end.root[1] - last.root[1]).abs() < 0.005);
    assert!(r.fitness.unwrap() < 0.01);
}

/// In free space (no gravity), a 200/5 force-based drive takes a hinge to a 1 rad target
/// within 0.3 s, with positive angles rotating the distal half about module +x (right hand).
#[test]
fn a_hinge_reaches_a_one_radian_target_within_0_3_s() {
    let g = sine_genome(chain(2, 0, Angle::D0), still);
    let layout = Layout::new(&g.shape());
    let expressed = prune::expressed(&layout);
    let mut robot = Robot::build(&layout, &expressed, &EvalSettings::default());
    robot.world.gravity = Vector::ZERO;
    let hinge = robot.hinge[1].unwrap();
    robot
        .world
        .impulse_joints
        .get_mut(hinge, true)
        .unwrap()
        .data
        .set_motor_position(JointAxis::AngX, 1.0, 200.0, 5.0);
    // The hinge first reaches the target within 0.3 s; the 200/5 drive on a module's distal
    // half is underdamped (ζ ≈ 0.3), so it overshoots, and from 0.3 s on it stays within 0.06
    // rad; by 1.5 s it has settled.
    let mut first_reached = None;
    for step in 1..=75u32 {
        robot.world.step();
        let angle = robot.hinge_angle(1).unwrap();
        if first_reached.is_none() && angle >= 1.0 {
            first_reached = Some(step);
        }
        if step >= 15 {
            // (From 0.3 s on.)
            assert!(
                (angle - 1.0).abs() < 0.06,
                "at {} s the hinge is at {angle}",
                f64::from(step) * 0.02
            );
        }
    }
    let first = first_reached.expect("the hinge never reached 1 rad");
    assert!(
        first <= 15,
        "first reached the target after {} s",
        f64::from(first) * 0.02
    );
    let settled = robot.hinge_angle(1).unwrap();
    assert!((settled - 1.0).abs() < 0.01, "settled at {settled}");
    // Positive angles rotate the distal half about module +x by the right-hand rule: seen from
    // the parent's distal frame, the child's long axis R_x(+1)·ŷ = (0, cos 1, sin 1).
    let parent = robot.distal[0].unwrap();
    let child = robot.distal[1].unwrap();
    let axis = robot.world.bodies[parent].rotation().inverse()
        * (*robot.world.bodies[child].rotation() * Vector::Y);
    assert!(
        (axis.y - 1.0f32.cos()).abs() < 0.01 && (axis.z - 1.0f32.sin()).abs() < 0.01,
        "{axis:?}"
    );
}

/// The model, and model version 1.
const SOLVERS: [(&str, Variant); 2] = [
    ("the model", Variant::MODEL),
    (
        "model version 1",
        Variant {
            solver: Solver::VERSION_1,
            ..Variant::MODEL
        },
    ),
];

/// Limits and anchors hold over a full episode of a 15-module body under vigorous sine
/// control: limit overshoot below 5° and hinge anchor gaps below 0.05 units.
#[test]
fn joints_hold_over_a_full_episode_of_a_15_module_body() {
    // Three five-module chains on the root's faces, with mixed angles.
    let mut root = TreeNode::leaf(Angle::D0, ());
    root.children[0] = Some(Box::new(chain(5, 0, Angle::D90)));
    root.children[1] = Some(Box::new(chain(4, 0, Angle::D0)));
    root.children[2] = Some(Box::new(chain(5, 0, Angle::D180)));
    let g = sine_genome(root, |i| SineParams {
        amplitude: 0.6 + 0.1 * (i % 5) as f64,
        phase: 0.7 * i as f64,
        offset: if i % 2 == 0 { 0.3 } else { -0.2 },
    });
    assert_eq!(g.module_count(), 15);
    for (name, variant) in SOLVERS {
        let mut acc = Accuracy::default();
        let r = evaluate_with(
            &g,
            &no_early_stop(),
            Probes {
                accuracy: Some(&mut acc),
                variant,
                ..Probes::default()
            },
        );
        assert_eq!(r.status, Status::Ok, "{name}");
        assert_eq!(r.sim_steps, Some(1100), "{name}");
        assert!(
            acc.limit_excess_deg < 5.0,
            "{name}: limit overshoot {}°",
            acc.limit_excess_deg
        );
        assert!(
            acc.anchor_gap < 0.05,
            "{name}: anchor gap {}",
            acc.anchor_gap
        );
        assert!(
            acc.max_angular_speed <= 7.0 + 1e-3,
            "{name}: angular speed {}",
            acc.max_angular_speed
        );
    }
}

/// A robot whose targets never move scores almost nothing and stops at the first check.
#[test]
fn a_passive_robot_stops_early_at_six_seconds() {
    let g = sine_genome(chain(4, 1, Angle::D90), still);
    for (name, variant) in SOLVERS {
        let r = evaluate_variant(&g, &EvalSettings::default(), variant);
        assert_eq!(r.status, Status::Ok, "{name}");
        assert!(r.fitness.unwrap() < 0.05, "{name}: fitness {:?}", r.fitness);
        assert!(r.early_stopped, "{name}");
        assert_eq!(r.stop_time, 6.0, "{name}");
        assert_eq!(r.sim_steps, Some(300), "{name}");

        // Once at rest it stays at rest: no solver jitter over the rest of a full episode.
        let mut trace = Vec::new();
        evaluate_with(
            &g,
            &no_early_stop(),
            Probes {
                trace: Some(&mut trace),
                variant,
                ..Probes::default()
            },
        );
        let root_at = |t: f64| {
            trace
                .iter()
                .find(|row| row.module == 0 && (row.t - t).abs() < 1e-9)
                .unwrap()
                .root
        };
        let (a, b) = (root_at(10.0), root_at(21.8));
        let drift = (0..3).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max);
        assert!(
            drift < 0.01,
            "{name}: a passive robot moved {drift} units between t = 10 s and 21.8 s"
        );
    }
}

/// The 7 rad/s cap binds: without it CTRNN robots' bodies spin faster; with it, none does.
#[test]
fn the_angular_speed_cap_binds_and_holds() {
    let (mut uncapped_max, mut capped_max) = (0.0f64, 0.0f64);
    for i in 0..12 {
        let kind = [
            modbots_common::ControllerKind::Centralized,
            modbots_common::ControllerKind::Decentralized,
        ][i % 2];
        let g = Genome::random(
            kind,
            &modbots_common::body::InitialBody::default(),
            &mut modbots_common::rng::Rng::new(
                5,
                modbots_common::rng::Stream::Initial {
                    individual: i as u64,
                },
            ),
        );
        for (cap, max) in [(0.0, &mut uncapped_max), (7.0, &mut capped_max)] {
            let settings = EvalSettings {
                angular_speed_cap: cap,
                ..no_early_stop()
            };
            let mut acc = Accuracy::default();
            evaluate_with(
                &g,
                &settings,
                Probes {
                    accuracy: Some(&mut acc),
                    ..Probes::default()
                },
            );
            *max = max.max(acc.max_angular_speed);
        }
    }
    assert!(
        uncapped_max > 7.5,
        "no body ever exceeded 7 rad/s without the cap ({uncapped_max}): the test tests nothing"
    );
    assert!(
        capped_max <= 7.0 + 1e-3,
        "a body spun at {capped_max} rad/s with the cap"
    );
}

#[test]
fn the_health_guard_turns_faults_into_failed_results() {
    let g = sine_genome(chain(3, 0, Angle::D0), |_| SineParams {
        amplitude: 1.0,
        phase: 0.0,
        offset: 0.0,
    });
    for fault in [Fault::NanAfter(250), Fault::KickAfter(250, 1.0e4)] {
        let r = evaluate_with(
            &g,
            &EvalSettings::default(),
            Probes {
                fault: Some(fault),
                ..Probes::default()
            },
        );
        let Status::Failed { reason } = &r.status else {
            panic!("{fault:?}: not failed: {r:?}")
        };
        assert!(r.fitness.is_none(), "a failed episode has no fitness");
        assert!(reason.contains("t = 5.00 s"), "{reason}");
        match fault {
            Fault::NanAfter(_) => assert!(reason.contains("non-finite"), "{reason}"),
            Fault::KickAfter(..) => {
                assert!(reason.contains("exceeds the health limit"), "{reason}")
            }
        }
        assert_eq!(r.sim_steps, Some(250));
    }
}

/// The same genome gives bit-identical results every time and on any thread.
#[test]
fn evaluations_are_bit_identical_across_runs_and_threads() {
    let genomes: Vec<Genome> = (0..8)
        .map(|i| {
            let shape = modbots_common::body::InitialBody::default();
            let kind = modbots_common::ControllerKind::ALL[i % 4];
            Genome::random(
                kind,
                &shape,
                &mut modbots_common::rng::Rng::new(
                    99,
                    modbots_common::rng::Stream::Initial {
                        individual: i as u64,
                    },
                ),
            )
        })
        .collect();
    let settings = no_early_stop();
    let here: Vec<_> = genomes.iter().map(|g| evaluate(g, &settings)).collect();
    let there: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = genomes
            .iter()
            .map(|g| s.spawn(|| evaluate(g, &settings)))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (a, b) in here.iter().zip(&there) {
        assert_eq!(a.fitness.map(f64::to_bits), b.fitness.map(f64::to_bits));
        assert_eq!(a, b);
    }
}

/// The vendored rapier's switch works: at model version 1's substeps, speculative limits cut
/// the p90 limit overshoot of the bench bodies by at least 40 % (2.3° to 0.8° on 100 of them),
/// and the model's solver stays within the joint bounds (3°, 0.05).
#[test]
fn speculative_limits_hold_the_stops_and_the_model_keeps_the_bounds() {
    use modbots_worker::bench::{BenchConfig, run};
    let bench = |solver: Solver| {
        run(&BenchConfig {
            count: 25,
            seed: 1,
            controller: modbots_common::ControllerKind::Sine,
            modules: None,
            variant: Variant {
                solver,
                ..Variant::MODEL
            },
        })
        .unwrap()
    };
    let upstream = bench(Solver::VERSION_1);
    let speculative = bench(Solver {
        speculative_limits: true,
        ..Solver::VERSION_1
    });
    assert!(
        speculative.limit_excess_deg_p90 < 0.6 * upstream.limit_excess_deg_p90,
        "speculative {}° against upstream {}°",
        speculative.limit_excess_deg_p90,
        upstream.limit_excess_deg_p90
    );
    assert!(!upstream.model_solver && !speculative.model_solver);
    let model = bench(Solver::MODEL);
    assert!(model.model_solver);
    assert!(
        model.limit_excess_deg_p90 < 3.0 && model.anchor_gap_p90 < 0.05,
        "the model: {}°, gap {}",
        model.limit_excess_deg_p90,
        model.anchor_gap_p90
    );
}
