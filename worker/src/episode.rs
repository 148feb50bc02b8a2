//! One evaluation: layout, pruning, world, the settle and controller episode, and the fitness.
//!
//! Timing (`docs/reference.md` §6.7, as decided): control step k lasts `physics_steps_per_control` physics steps.
//! Steps k < `settle_steps` hold every target at 0 and do not call the controller. At every
//! later step the controller is called with the sensor readings and the targets become
//! θ* = 2·atan(action), unclamped (the ±90° limit is the joint's). The start point is observed
//! at k = settle (t = 2 s); the end after the last call's physics (t = 22 s), or, with
//! `end_at_last_call`, at the last call itself. Early stop checks (reference §6.9) run at
//! k = settle + first, then every `every` steps, each against the previous check.
//!
//! An episode's length is fixed by its step counts, so the result never depends on the
//! machine's speed. The health guard turns a non-finite state or an absurd speed into a
//! `failed` result with its reason, never into a fitness.

use crate::layout::Layout;
use crate::model::{DAMPING, Robot, STIFFNESS, Variant};
use crate::prune;
use crate::sensors::FaceRays;
use modbots_common::controller::robot::{ModuleAction, RobotController, Sensors};
use modbots_common::{EvalSettings, Genome};
/// The evaluation contract (defined in `modbots-common`, which master and worker share).
pub use modbots_common::{Evaluation, Status};
use rapier3d::prelude::*;

/// One row of the trace: one module at one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    /// Control step numbered as `genome activate` numbers calls: 1 for the first controller
    /// call, ≤ 0 during the settle.
    pub step: i64,
    /// Simulated time at the observation, s.
    pub t: f64,
    /// DFS index.
    pub module: usize,
    /// The three face readings.
    pub sensors: Sensors,
    /// Raw controller value (0 during the settle).
    pub output: f64,
    /// Value after the forcing rules (0 during the settle).
    pub action: f64,
    /// Hinge target θ* = 2·atan(action), radians.
    pub target_angle: f64,
    /// Hinge angle at the observation, radians.
    pub joint_angle: f64,
    /// The tracked point.
    pub root: [f64; 3],
}

/// Joint accuracy over the control phase (for `bench`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Accuracy {
    /// Largest joint-limit overshoot, degrees.
    pub limit_excess_deg: f64,
    /// Largest distance between a hinge's two anchor points.
    pub anchor_gap: f64,
    /// Largest world angular speed of any body after a physics step (after the cap), rad/s.
    pub max_angular_speed: f64,
}

/// Faults injected by tests to exercise the health guard.
#[doc(hidden)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Set the root's velocity to NaN after this physics step.
    NanAfter(u64),
    /// Set the root's velocity to this speed (units/s, along x) after this physics step.
    KickAfter(u64, f32),
}

/// What to record besides the result.
#[derive(Debug, Default)]
pub struct Probes<'a> {
    /// Receives one row per module per control step.
    pub trace: Option<&'a mut Vec<TraceRow>>,
    /// Receives the joint accuracy of the control phase.
    pub accuracy: Option<&'a mut Accuracy>,
    /// Receives the bodies' boxes and their poses after every physics step.
    pub motion: Option<&'a mut crate::motion::Motion>,
    /// The model to simulate: [`Variant::MODEL`] unless a study asks for another
    /// (`docs/engines.md`), whose results are then not the model version's.
    pub variant: Variant,
    #[doc(hidden)]
    pub fault: Option<Fault>,
}

/// Evaluates a genome. A panic inside the engine (which a pathological state can provoke before
/// the health guard sees it) becomes a `failed` result with the panic's message: it is as
/// deterministic as any other outcome, and a run must be able to record it and go on.
pub fn evaluate(genome: &Genome, settings: &EvalSettings) -> Evaluation {
    evaluate_variant(genome, settings, Variant::MODEL)
}

/// [`evaluate`] under a variant of the model, such as an earlier model version's
/// ([`Variant::of_model`]).
pub fn evaluate_variant(genome: &Genome, settings: &EvalSettings, variant: Variant) -> Evaluation {
    let probes = Probes {
        variant,
        ..Probes::default()
    };
    let run = std::panic::AssertUnwindSafe(|| evaluate_with(genome, settings, probes));
    std::panic::catch_unwind(run).unwrap_or_else(|panic| {
        let message = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into());
        Evaluation {
            status: Status::Failed {
                reason: format!("the simulation panicked: {message}"),
            },
            fitness: None,
            expressed: Vec::new(),
            genome_modules: genome.module_count(),
            early_stopped: false,
            stop_time: 0.0,
            sim_steps: Some(0),
        }
    })
}

/// The robot, built and pruned, ready for an episode (world building is separate so that
/// benchmarks can time the episode alone).
pub struct Prepared {
    robot: Robot,
    genome_modules: usize,
}

/// Lays out, prunes and builds the robot of `genome` under `variant` ([`Variant::MODEL`] for
/// the model itself).
pub fn prepare_variant(genome: &Genome, settings: &EvalSettings, variant: Variant) -> Prepared {
    let layout = Layout::new(&genome.shape());
    let expressed = prune::expressed(&layout);
    Prepared {
        robot: Robot::build_variant(&layout, &expressed, settings, variant),
        genome_modules: genome.module_count(),
    }
}

/// Evaluates a genome, recording what `probes` asks for.
pub fn evaluate_with(genome: &Genome, settings: &EvalSettings, probes: Probes) -> Evaluation {
    let prepared = prepare_variant(genome, settings, probes.variant);
    run_prepared(prepared, genome, settings, probes)
}

fn tracked(robot: &Robot) -> [f64; 3] {
    let t = robot.world.bodies[robot.distal[0].expect("the root is expressed")].translation();
    [f64::from(t.x), f64::from(t.y), f64::from(t.z)]
}

fn planar_distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    libm::hypot(a[0] - b[0], a[2] - b[2])
}

/// Clamps every body's angular speed to `cap` and checks the health of every body. Bodies are
/// read immutably; `get_mut` (which marks a body modified in rapier) only when clamping.
fn after_physics_step(
    robot: &mut Robot,
    cap: f32,
    max_speed: f32,
    handles: &[RigidBodyHandle],
) -> Result<(), String> {
    for &h in handles {
        let b = &robot.world.bodies[h];
        let (w, vlin, p) = (b.angvel(), b.linvel(), b.translation());
        if !(w.is_finite() && vlin.is_finite() && p.is_finite() && b.rotation().is_finite()) {
            return Err("non-finite body state (position, rotation or velocity)".into());
        }
        let speed = vlin.length();
        if speed > max_speed {
            return Err(format!(
                "body speed {speed:.1} units/s exceeds the health limit {max_speed}"
            ));
        }
        if cap > 0.0 {
            let s = w.length();
            if s > cap {
                robot.world.bodies[h].set_angvel(w * (cap / s), true);
            }
        }
    }
    Ok(())
}

/// Runs an already prepared robot (see [`prepare_variant`]); building is kept out so
/// benchmarks can time the episode alone.
pub fn run_prepared(
    prepared: Prepared,
    genome: &Genome,
    settings: &EvalSettings,
    mut probes: Probes,
) -> Evaluation {
    let Prepared {
        mut robot,
        genome_modules,
    } = prepared;
    let n = genome_modules;
    let expressed: Vec<usize> = (0..n).filter(|&i| robot.expressed[i]).collect();
    let handles: Vec<RigidBodyHandle> = std::iter::once(robot.root_proximal)
        .chain(robot.distal.iter().flatten().copied())
        .collect();
    if let Some(motion) = probes.motion.as_deref_mut() {
        motion.start(&robot, &handles);
    }
    let hinges: Vec<(usize, ImpulseJointHandle)> = (0..n)
        .filter_map(|m| robot.hinge[m].map(|h| (m, h)))
        .collect();
    let rays = FaceRays::default();
    let mut controller = RobotController::new(genome, settings);
    // Sine is open loop: its episodes cast no rays (unless a trace records them).
    let reads_sensors = !matches!(genome, Genome::Sine { .. });
    let mut applied = vec![0.0f32; n];
    let mut sensors = vec![[0.0; 3]; n];
    let mut actions = vec![
        ModuleAction {
            output: 0.0,
            action: 0.0
        };
        n
    ];
    let mut targets = vec![0.0f64; n];

    let control_dt = settings.control_step();
    let settle = u64::from(settings.settle_steps);
    let calls = u64::from(settings.controller_steps);
    let total = settle + calls;
    let first_check = settle + u64::from(settings.early_stop_first);
    let every = u64::from(settings.early_stop_every);
    let tol = settings.early_stop_tolerance;
    let cap = settings.angular_speed_cap as f32;
    let max_speed = settings.max_body_speed as f32;
    let physics_per_control = u64::from(settings.physics_steps_per_control);

    let mut sim_steps = 0u64;
    let mut start = [0.0; 3];
    let mut reference = [0.0; 3];
    let outcome = |status, fitness, early_stopped, k: u64, sim_steps| Evaluation {
        status,
        fitness,
        expressed: expressed.clone(),
        genome_modules: n,
        early_stopped,
        stop_time: k as f64 * control_dt,
        sim_steps: Some(sim_steps),
    };

    for k in 0..=total {
        let p = tracked(&robot);
        if k == settle {
            start = p;
            reference = p;
        }
        let at_end = k == total || (settings.end_at_last_call && k + 1 == total);
        if settings.early_stop && k >= first_check && !at_end && (k - first_check) % every == 0 {
            let still = (0..3).all(|i| (p[i] - reference[i]).abs() <= tol);
            if still {
                return outcome(
                    Status::Ok,
                    Some(planar_distance(p, start)),
                    true,
                    k,
                    sim_steps,
                );
            }
            reference = p;
        }
        if k == total {
            return outcome(
                Status::Ok,
                Some(planar_distance(p, start)),
                false,
                k,
                sim_steps,
            );
        }
        let controlling = k >= settle;
        if (controlling && reads_sensors) || probes.trace.is_some() {
            rays.read(&robot, &mut sensors);
        }
        if controlling {
            controller.step(&sensors, &mut actions);
            for (t, a) in targets.iter_mut().zip(&actions) {
                *t = 2.0 * libm::atan(a.action);
            }
        }
        if let Some(trace) = probes.trace.as_deref_mut() {
            for &m in &expressed {
                let a = if controlling {
                    actions[m]
                } else {
                    ModuleAction {
                        output: 0.0,
                        action: 0.0,
                    }
                };
                trace.push(TraceRow {
                    step: k as i64 - settle as i64 + 1,
                    t: k as f64 * control_dt,
                    module: m,
                    sensors: sensors[m],
                    output: a.output,
                    action: a.action,
                    target_angle: if controlling { targets[m] } else { 0.0 },
                    joint_angle: robot.hinge_angle(m).unwrap_or(0.0),
                    root: p,
                });
            }
        }
        if settings.end_at_last_call && k + 1 == total {
            // The original observed its end point at its last call; that call's action is
            // computed (and traced) but never simulated.
            return outcome(
                Status::Ok,
                Some(planar_distance(tracked(&robot), start)),
                false,
                k,
                sim_steps,
            );
        }
        if controlling {
            // Only changed targets touch a joint: `get_mut` marks it modified in rapier. The
            // root's target stays 0 (the forcing rule), so its motor is never touched.
            for &(m, h) in &hinges {
                let target = targets[m] as f32;
                if target != applied[m] {
                    let joint = robot.world.impulse_joints.get_mut(h, false).expect("hinge");
                    joint
                        .data
                        .set_motor_position(JointAxis::AngX, target, STIFFNESS, DAMPING);
                    applied[m] = target;
                }
            }
        }
        for _ in 0..physics_per_control {
            robot.world.step();
            sim_steps += 1;
            if let Some(motion) = probes.motion.as_deref_mut() {
                motion.record(&robot, &handles, sim_steps as f64 * settings.physics_step);
            }
            if let Some(fault) = probes.fault {
                inject(&mut robot, fault, sim_steps);
            }
            if let Err(reason) = after_physics_step(&mut robot, cap, max_speed, &handles) {
                return outcome(
                    Status::Failed {
                        reason: format!(
                            "{reason} at t = {:.2} s",
                            sim_steps as f64 * settings.physics_step
                        ),
                    },
                    None,
                    false,
                    k,
                    sim_steps,
                );
            }
            if controlling && let Some(acc) = probes.accuracy.as_deref_mut() {
                for &h in &handles {
                    let w = f64::from(robot.world.bodies[h].angvel().length());
                    acc.max_angular_speed = acc.max_angular_speed.max(w);
                }
                for &(m, _) in &hinges {
                    let angle = robot.hinge_angle(m).unwrap_or(0.0).abs();
                    let excess = (angle - std::f64::consts::FRAC_PI_2).max(0.0).to_degrees();
                    acc.limit_excess_deg = acc.limit_excess_deg.max(excess);
                    acc.anchor_gap = acc.anchor_gap.max(robot.anchor_gap(m).unwrap_or(0.0));
                }
            }
        }
    }
    unreachable!("the loop returns at k == total")
}

fn inject(robot: &mut Robot, fault: Fault, step: u64) {
    let root = robot.distal[0].expect("root");
    match fault {
        Fault::NanAfter(s) if s == step => {
            robot.world.bodies[root].set_linvel(Vector::new(f32::NAN, 0.0, 0.0), true);
        }
        Fault::KickAfter(s, speed) if s == step => {
            robot.world.bodies[root].set_linvel(Vector::new(speed, 0.0, 0.0), true);
        }
        _ => {}
    }
}
