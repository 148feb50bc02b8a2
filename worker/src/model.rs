//! The rapier model of an expressed body (`docs/reference.md` §6.1–§6.3).
//!
//! **Bodies.** One rigid body per module's distal half, which also carries the proximal halves
//! of that module's expressed children (they are rigidly attached to it in the original, by a
//! fixed joint), plus one body for the root's proximal half: n + 1 bodies, n revolute joints and
//! no fixed joints. This is physically the same multibody as the original's two bodies per
//! module with fixed attachments, and it is both faster and more accurate than fixed joints
//! (which drift under impulse solving).
//!
//! **Frames.** A distal body's frame is its module's frame moved to the hinge point
//! (0, 0.754, 0): its origin is on the hinge axis, and for the root it is the tracked point of
//! the fitness. The root's proximal body uses the root module's frame.
//!
//! **Contacts.** The original disables collisions only between bodies joined by a joint: a
//! module's two halves, and a child's proximal half with its parent's distal half (here one
//! body, which rapier never self-collides). Here each hinge's contacts are switched off, which
//! also drops a module's distal half against its parent's distal half and siblings' proximal
//! halves, and its children's proximal halves against its own proximal half. Those pairs can
//! never touch within the ±90° limits (plus a 10° margin): `tests/contacts.rs` checks every
//! angle-gene combination at every hinge angle. So the switch is physically the same model,
//! and it saves about 30 % of an episode's cost against filtering pairs one by one. Collision
//! groups (`HingeGroups`) also keep those pairs out of the broad phase.
//!
//! **Colliders.** A face plate carrying a child is one box with that child's parent plate
//! ([`Part::Seam`]): four colliders per module instead of five. Colliders carry no mass; each
//! body's mass properties are the sum of the original five boxes per module.
//!
//! **Damping.** Proximal halves have angular damping 0.05 and distal halves 0 in the original. A
//! compound body gets 0.05 × the proximal share of its mass (so the root's proximal body 0.05,
//! a distal body with k children 0.05 · 5k / (5 + 5k)), see `docs/simulation.md`.

use crate::geometry::{
    BoxShape, CUBE, FACE_PLATES, HINGE, PARENT_PLATE, Rot, SITES, V3, add, half_masses, sub,
};
use crate::layout::Layout;
use crate::prune::FLOOR_Y;
use modbots_common::{EvalSettings, ModelVersion};
use rapier3d::prelude::*;

/// Hinge drive stiffness, torque per radian (the original's 200, force-based).
pub const STIFFNESS: f32 = 200.0;
/// Hinge drive damping, torque per rad/s.
pub const DAMPING: f32 = 5.0;
/// Hinge limits, radians.
pub const LIMIT: f32 = std::f32::consts::FRAC_PI_2;
/// Module friction (combined by averaging: 0.8 against the floor, 0.6 between modules).
pub const MODULE_FRICTION: f32 = 0.6;
/// Floor friction.
pub const FLOOR_FRICTION: f32 = 1.0;
/// Angular damping of proximal halves (distal halves: 0).
pub const PROXIMAL_ANGULAR_DAMPING: f32 = 0.05;
/// Gravity along world y.
pub const GRAVITY: f32 = -9.81;
/// Internal stabilization iterations per substep (rapier's default), in every model version. 0
/// would save ~15 %, but then a resting robot never comes to rest: it jitters by tenths of a
/// unit (see `docs/simulation.md`).
pub const STABILIZATION_ITERATIONS: usize = 1;
/// The fastest a penetration (or a joint's position error) is corrected, units/s. Unity's
/// default maximum depenetration velocity is 10; rapier's default of 3 corrects a joint pushed
/// past its limit at only 3.4° per step, which left overshoots ~0.3° larger.
pub const MAX_CORRECTIVE_VELOCITY: f32 = 10.0;

/// Gyroscopic torques in the integrator. Rapier turns them on by default; PhysX (the original's
/// engine, through Unity) leaves them off unless asked, so they are off here too.
pub const GYROSCOPIC: bool = false;

/// The solver's settings: rapier's substeps and iterations, and whether joint limits are
/// speculative (the vendored rapier's switch, `vendor/rapier3d/README.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Solver {
    /// Solver iterations (rapier's substeps) per physics step.
    pub substeps: usize,
    /// Internal PGS iterations per substep.
    pub pgs_iterations: usize,
    /// Internal stabilization iterations per substep.
    pub stabilization_iterations: usize,
    /// Speculative angular limits: a hinge approaches its stop at most at gap ÷ substep, so
    /// the stop holds before it is crossed (upstream rapier corrects it after).
    pub speculative_limits: bool,
}

impl Solver {
    /// Model version 1's: 3 substeps of 2 PGS iterations, with upstream rapier's limits, which
    /// act only once a hinge is past its stop. Chosen with `modbots-worker bench --count 100` on
    /// seeds 1–3: it keeps the p90 limit overshoot at 2.2–2.5° and anchor gaps under 0.02;
    /// 2 × 2 reached 3.5–3.6° on seeds 2 and 3, and 3 × 1 let a passive robot creep.
    pub const VERSION_1: Solver = Solver {
        substeps: 3,
        pgs_iterations: 2,
        stabilization_iterations: STABILIZATION_ITERATIONS,
        speculative_limits: false,
    };

    /// Model version 2's: one substep of five PGS iterations with speculative limits. On bench
    /// seeds 1–3 it keeps the p90 limit overshoot at 1.4–1.6° and anchor gaps at 0.025–0.027
    /// (version 1: 2.2–2.5° and 0.014–0.018) for 1.3–1.5 times version 1's episode rate
    /// (`docs/simulation.md`, "Speculative limits"); `tests/physics.rs` holds both versions to
    /// the same joint and rest bounds.
    pub const VERSION_2: Solver = Solver {
        substeps: 1,
        pgs_iterations: 5,
        stabilization_iterations: STABILIZATION_ITERATIONS,
        speculative_limits: true,
    };

    /// This build's model's ([`MODEL_VERSION`](modbots_common::MODEL_VERSION)).
    pub const MODEL: Solver = Solver::VERSION_2;

    /// The solver of a model version, if this build can simulate it. Model versions differ
    /// only in their solver so far, and the vendored rapier with its switch off is upstream's
    /// to the bit, so this build reproduces every earlier version's results
    /// (`worker/tests/golden/evaluations-v1.json`).
    pub fn of(version: ModelVersion) -> Option<Solver> {
        SOLVERS
            .iter()
            .find(|(v, _)| *v == version.0)
            .map(|&(_, solver)| solver)
    }
}

/// Every model version this build can simulate, oldest first, with its solver; the last is
/// this build's own ([`MODEL_VERSION`](modbots_common::MODEL_VERSION)).
const SOLVERS: [(u32, Solver); 2] = [(1, Solver::VERSION_1), (2, Solver::VERSION_2)];

/// The model versions this build can simulate, oldest first: what `modbots replay` and
/// `modbots-worker eval --model-version` accept.
pub fn simulated_versions() -> impl Iterator<Item = ModelVersion> {
    SOLVERS.iter().map(|&(v, _)| ModelVersion(v))
}

/// A variation of the model, for studies of how much results depend on it (`docs/engines.md`)
/// and of the solver (`docs/simulation.md`). [`Variant::MODEL`] is the model itself. Any other
/// variant's results are not the model version's, so only `modbots-worker eval` and `bench`
/// take one; nothing that stores, caches or serves results does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Variant {
    /// Module friction, combined with the floor's by the mean (the model's: [`MODULE_FRICTION`]).
    pub module_friction: f32,
    /// The solver (the model's: [`Solver::MODEL`]).
    pub solver: Solver,
}

impl Variant {
    /// The model itself.
    pub const MODEL: Variant = Variant {
        module_friction: MODULE_FRICTION,
        solver: Solver::MODEL,
    };

    /// A model version's own model, if this build can simulate it: the same results, bit for
    /// bit, as a build of that version gave.
    pub fn of_model(version: ModelVersion) -> Option<Variant> {
        Solver::of(version).map(|solver| Variant {
            solver,
            ..Variant::MODEL
        })
    }
}

impl Default for Variant {
    fn default() -> Variant {
        Variant::MODEL
    }
}

/// What a collider is, stored in its `user_data` (0 for the floor; otherwise
/// `(module + 1) << 4 | part`): sensor rays use it to skip their own module's face plates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// The floor.
    Floor,
    /// A module's proximal half (parent plate or cube).
    Proximal(usize),
    /// A module's face plate of the given slot (distal half).
    FacePlate(usize, usize),
    /// The face plate of a module's slot and the parent plate of the child that it carries, as
    /// one box. The two plates are rigidly attached, face to face across a 0.015 gap that
    /// nothing can enter, so one box bounding both has the same outer surface (within the child
    /// plate's 0.002 offset) and saves a collider per module.
    Seam {
        /// The module whose face plate it is.
        module: usize,
        /// The slot of that face.
        slot: usize,
        /// The child whose parent plate it also is.
        child: usize,
    },
}

impl Part {
    fn encode(self) -> u128 {
        match self {
            Part::Floor => 0,
            Part::Proximal(m) => ((m as u128 + 1) << 4) | 1,
            Part::FacePlate(m, slot) => ((m as u128 + 1) << 4) | (2 + slot as u128),
            Part::Seam {
                module: m,
                slot,
                child,
            } => ((child as u128 + 1) << 64) | ((m as u128 + 1) << 4) | (2 + slot as u128),
        }
    }

    /// Decodes a collider's `user_data`.
    pub fn decode(data: u128) -> Part {
        if data == 0 {
            return Part::Floor;
        }
        let module = ((data >> 4) & 0xFFFF_FFFF) as usize - 1;
        let child = (data >> 64) as usize;
        match data & 0xF {
            1 => Part::Proximal(module),
            p if child > 0 => Part::Seam {
                module,
                slot: p as usize - 2,
                child: child - 1,
            },
            p => Part::FacePlate(module, p as usize - 2),
        }
    }
}

/// A built robot: the world and handles to its parts, by DFS index.
pub struct Robot {
    /// The physics world (floor, robot, gravity, solver settings).
    pub world: PhysicsWorld,
    /// Which genome modules have bodies.
    pub expressed: Vec<bool>,
    /// The root's proximal body.
    pub root_proximal: RigidBodyHandle,
    /// Each expressed module's distal body.
    pub distal: Vec<Option<RigidBodyHandle>>,
    /// Each expressed module's hinge.
    pub hinge: Vec<Option<ImpulseJointHandle>>,
    /// Each hinge's joint-frame rotation in the body holding the module's proximal half (in
    /// the distal body the joint frame is the body frame itself).
    pub hinge_frames: Vec<Option<Rotation>>,
    /// Each expressed module's hinge anchor in its two bodies' frames (for the anchor gap).
    pub hinge_anchors: Vec<Option<(RigidBodyHandle, Vector)>>,
    /// Each expressed module's child slots that carry an expressed child.
    pub occupied: Vec<[bool; 3]>,
}

/// A layout vector (f64) as rapier's (f32): the one rounding between layout and engine.
pub(crate) fn v(a: V3) -> Vector {
    Vector::new(a[0] as f32, a[1] as f32, a[2] as f32)
}

fn rotation(r: &Rot) -> Rotation {
    let [w, x, y, z] = r.quaternion();
    Rotation::from_xyzw(x as f32, y as f32, z as f32, w as f32).normalize()
}

fn pose(t: V3, r: &Rot) -> Pose {
    Pose::from_parts(v(t), rotation(r))
}

/// The world-frame (at neutral pose) of a module's distal body.
fn distal_frame(layout: &Layout, m: usize) -> (V3, Rot) {
    let f = &layout.frames[m];
    (f.point(HINGE), f.rot)
}

/// A collider for a box given in its body's frame. Colliders carry no mass: each body's mass
/// properties are set from the original boxes (see [`mass_properties`]), so merging boxes for
/// contact changes no inertia.
fn cuboid(b: &BoxShape, part: Part, groups: InteractionGroups, friction: f32) -> ColliderBuilder {
    ColliderBuilder::cuboid(b.half[0] as f32, b.half[1] as f32, b.half[2] as f32)
        .translation(v(b.centre))
        .collision_groups(groups)
        .density(0.0)
        .friction(friction)
        .friction_combine_rule(CoefficientCombineRule::Average)
        .restitution(0.0)
        .user_data(part.encode())
}

/// Box `b` of a module frame placed in a body frame by (t, r): still axis-aligned, as `r` is a
/// multiple of 90°.
fn placed(b: &BoxShape, t: V3, r: &Rot) -> BoxShape {
    BoxShape {
        centre: add(t, r.apply(b.centre)),
        half: r.apply_extents(b.half),
    }
}

/// The smallest box holding two axis-aligned boxes.
fn union(a: &BoxShape, b: &BoxShape) -> BoxShape {
    let lo = |x: &BoxShape, i: usize| x.centre[i] - x.half[i];
    let hi = |x: &BoxShape, i: usize| x.centre[i] + x.half[i];
    let mut out = *a;
    for i in 0..3 {
        let (l, h) = (lo(a, i).min(lo(b, i)), hi(a, i).max(hi(b, i)));
        out.centre[i] = (l + h) / 2.0;
        out.half[i] = (h - l) / 2.0;
    }
    out
}

/// The mass properties of a body made of uniform boxes (each with its own mass), in the body's
/// frame: the original's halves, whatever boxes the colliders use.
fn mass_properties(pieces: &[(BoxShape, f64)]) -> MassProperties {
    pieces
        .iter()
        .map(|(b, mass)| {
            let density = mass / crate::geometry::volume(b);
            MassProperties::from_cuboid(density as f32, v(b.half))
                .transform_by(&Pose::from_translation(v(b.centre)))
        })
        .fold(MassProperties::default(), |a, b| a + b)
}

impl Robot {
    /// Builds the world for the expressed modules of a laid-out body.
    pub fn build(layout: &Layout, expressed: &[bool], settings: &EvalSettings) -> Robot {
        Robot::build_variant(layout, expressed, settings, Variant::MODEL)
    }

    /// [`Robot::build`] for a variant of the model (`docs/engines.md`).
    pub fn build_variant(
        layout: &Layout,
        expressed: &[bool],
        settings: &EvalSettings,
        variant: Variant,
    ) -> Robot {
        let Variant {
            module_friction,
            solver:
                Solver {
                    substeps,
                    pgs_iterations,
                    stabilization_iterations,
                    speculative_limits,
                },
        } = variant;
        let n = layout.len();
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, GRAVITY, 0.0);
        world.integration_parameters.dt = settings.physics_step as f32;
        world.integration_parameters.num_solver_iterations = substeps;
        world.integration_parameters.num_internal_pgs_iterations = pgs_iterations;
        world
            .integration_parameters
            .num_internal_stabilization_iterations = stabilization_iterations;
        world.integration_parameters.speculative_angular_limits = speculative_limits;
        world
            .integration_parameters
            .normalized_max_corrective_velocity = MAX_CORRECTIVE_VELOCITY;
        // No continuous collision detection, as PhysX's default (discrete) in the original: a
        // body moves at most ~0.14 per step here, and the floor is a half-space that cannot
        // be tunnelled through. Costs ~9 % otherwise.
        world.integration_parameters.max_ccd_substeps = 0;
        // A robot has at most a few hundred colliders and a floor, so rapier's incremental BVH
        // re-optimization costs more than it saves: without it an episode is ~5 % cheaper
        // and bit-identical (the same pairs are found either way).
        world.broad_phase =
            BroadPhaseBvh::with_optimization_strategy(BvhOptimizationStrategy::None);

        let floor = ColliderBuilder::new(SharedShape::halfspace(Vector::Y))
            .translation(Vector::new(0.0, FLOOR_Y as f32, 0.0))
            .friction(FLOOR_FRICTION)
            .friction_combine_rule(CoefficientCombineRule::Average)
            .restitution(0.0)
            .user_data(Part::Floor.encode());
        world.colliders.insert(floor);

        let [plate_mass, cube_mass] = half_masses([&PARENT_PLATE, &CUBE]);
        let face_masses = half_masses([&FACE_PLATES[0], &FACE_PLATES[1], &FACE_PLATES[2]]);
        let children = |m: usize| -> Vec<(usize, usize)> {
            (0..n)
                .filter(|&c| expressed[c])
                .filter_map(|c| layout.parent[c].filter(|p| p.0 == m).map(|p| (c, p.1)))
                .collect()
        };

        let groups = HingeGroups::new(layout, expressed);

        // The root's proximal half.
        let root = &layout.frames[0];
        let pieces = [(PARENT_PLATE, plate_mass), (CUBE, cube_mass)];
        let root_proximal = world.bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(pose(root.origin, &root.rot))
                .additional_mass_properties(mass_properties(&pieces))
                .angular_damping(PROXIMAL_ANGULAR_DAMPING)
                .can_sleep(false)
                .gyroscopic_forces_enabled(GYROSCOPIC),
        );
        for b in [&PARENT_PLATE, &CUBE] {
            let c = cuboid(
                b,
                Part::Proximal(0),
                groups.root_proximal(),
                module_friction,
            );
            world
                .colliders
                .insert_with_parent(c, root_proximal, &mut world.bodies);
        }

        let mut distal = vec![None; n];
        let mut occupied = vec![[false; 3]; n];
        for m in (0..n).filter(|&m| expressed[m]) {
            let kids = children(m);
            let proximal_share = 5.0 * kids.len() as f32 / (5.0 + 5.0 * kids.len() as f32);
            // Every box of this body, in its frame: the face plates, then each child's parent
            // plate and cube (axis-aligned here, as every rotation in a body is a multiple of
            // 90°).
            let plates =
                FACE_PLATES.map(|plate| placed(&plate, sub([0.0; 3], HINGE), &Rot::IDENTITY));
            let mut pieces: Vec<(BoxShape, f64)> = (0..3)
                .map(|slot| (plates[slot], face_masses[slot]))
                .collect();
            let mut seams: [Option<(usize, BoxShape)>; 3] = [None; 3];
            let mut cubes = Vec::with_capacity(kids.len());
            for &(c, slot) in &kids {
                occupied[m][slot] = true;
                let (t, r) = child_frame_in_distal(layout, m, c, slot);
                let child_plate = placed(&PARENT_PLATE, t, &r);
                let cube = placed(&CUBE, t, &r);
                pieces.push((child_plate, plate_mass));
                pieces.push((cube, cube_mass));
                seams[slot] = Some((c, union(&plates[slot], &child_plate)));
                cubes.push((c, cube));
            }
            let (origin, rot) = distal_frame(layout, m);
            let body = world.bodies.insert(
                RigidBodyBuilder::dynamic()
                    .pose(pose(origin, &rot))
                    .additional_mass_properties(mass_properties(&pieces))
                    .angular_damping(PROXIMAL_ANGULAR_DAMPING * proximal_share)
                    .can_sleep(false)
                    .gyroscopic_forces_enabled(GYROSCOPIC),
            );
            // Colliders: a face plate carrying a child is one box with the child's parent plate
            // (see `Part::Seam`), so a module adds four boxes, not five.
            let colliders = (0..3)
                .map(|slot| match seams[slot] {
                    Some((c, seam)) => (
                        seam,
                        Part::Seam {
                            module: m,
                            slot,
                            child: c,
                        },
                    ),
                    None => (plates[slot], Part::FacePlate(m, slot)),
                })
                .chain(cubes.into_iter().map(|(c, cube)| (cube, Part::Proximal(c))));
            for (b, part) in colliders {
                let col = cuboid(&b, part, groups.distal(m), module_friction);
                world
                    .colliders
                    .insert_with_parent(col, body, &mut world.bodies);
            }
            distal[m] = Some(body);
        }

        let mut hinge = vec![None; n];
        let mut hinge_frames = vec![None; n];
        let mut hinge_anchors = vec![None; n];
        for c in (0..n).filter(|&c| expressed[c]) {
            // Joint frame 1: the hinge in the body holding c's proximal half.
            let (body1, frame1) = match layout.parent[c] {
                None => (root_proximal, pose(HINGE, &Rot::IDENTITY)),
                Some((p, slot)) => {
                    let (t, r) = child_frame_in_distal(layout, p, c, slot);
                    (
                        distal[p].expect("parents of expressed modules are expressed"),
                        pose(add(t, r.apply(HINGE)), &r),
                    )
                }
            };
            let body2 = distal[c].expect("expressed");
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(frame1)
                .local_frame2(Pose::IDENTITY)
                .limits(JointAxis::AngX, [-LIMIT, LIMIT])
                .motor_model(JointAxis::AngX, MotorModel::ForceBased)
                .motor_position(JointAxis::AngX, 0.0, STIFFNESS, DAMPING)
                .contacts_enabled(false)
                .build();
            hinge[c] = Some(world.impulse_joints.insert(body1, body2, joint, true));
            hinge_frames[c] = Some(frame1.rotation);
            hinge_anchors[c] = Some((body1, frame1.translation));
        }

        // A step with dt = 0 registers the bodies and fills the broad phase without moving
        // anything, so scene queries (sensor rays) are valid before the first real step, e.g.
        // for the trace's settle rows. (`detect_collisions` would bypass the island manager and
        // leave the bodies inactive.) Done for every robot: part of the deterministic model.
        world.integration_parameters.dt = 0.0;
        world.step();
        world.integration_parameters.dt = settings.physics_step as f32;
        Robot {
            world,
            expressed: expressed.to_vec(),
            root_proximal,
            distal,
            hinge,
            hinge_frames,
            hinge_anchors,
            occupied,
        }
    }

    /// The hinge angle of module `m` (radians; positive rotates the distal half about module +x
    /// by the right-hand rule), as rapier's revolute joint measures it.
    pub fn hinge_angle(&self, m: usize) -> Option<f64> {
        let f1 = self.hinge_frames[m]?;
        let (b1, _) = self.hinge_anchors[m]?;
        let r1 = *self.world.bodies[b1].rotation() * f1;
        let r2 = *self.world.bodies[self.distal[m]?].rotation();
        let err = r1.inverse() * r2;
        let x = f64::from(err.x).clamp(-1.0, 1.0);
        let sign = if r1.dot(r2) < 0.0 { -1.0 } else { 1.0 };
        Some(sign * 2.0 * libm::asin(x))
    }

    /// Distance between the two anchor points of module `m`'s hinge (0 for a perfect joint).
    pub fn anchor_gap(&self, m: usize) -> Option<f64> {
        let (b1, anchor1) = self.hinge_anchors[m]?;
        let p1 = self.world.bodies[b1].position().transform_point(anchor1);
        let p2 = self.world.bodies[self.distal[m]?].translation();
        Some(f64::from((p1 - p2).length()))
    }
}

/// Collision groups that keep the body pairs joined by a hinge out of the broad phase.
///
/// The hinges already switch their pairs' contacts off, but rapier still finds those pairs in
/// its broad phase and revisits them in the narrow phase at every step; they are most of a
/// robot's overlapping pairs (a child's proximal half always touches its own distal half).
/// Groups drop them before that, so they change no contact and save the work.
///
/// Scheme: a parent body P gets its own group bit k(P); the bodies hinged to P as its children
/// are members of k(P) only, and P's filter is every bit but k(P). So P never meets its
/// children, while any other pair meets: a body X is in k(parent(X)) and only parent(X)
/// filters that bit out. With 32 bits, at most 31 parents get a bit of their own (in DFS
/// order); later parents' children share bit 31, which no filter drops, and rely on the
/// hinge's contact switch alone. The floor is in every group and meets everything.
struct HingeGroups {
    /// The groups of each module's distal body (which also carries its children's proximal
    /// halves), by DFS index.
    distal: Vec<InteractionGroups>,
}

impl HingeGroups {
    const SHARED: u32 = 31;

    fn new(layout: &Layout, expressed: &[bool]) -> HingeGroups {
        let n = layout.len();
        let parent = |m: usize| layout.parent[m].map(|p| p.0);
        let mut is_parent = vec![false; n];
        for c in (0..n).filter(|&c| expressed[c]) {
            if let Some(p) = parent(c) {
                is_parent[p] = true;
            }
        }
        // Each parent's own bit (`None`: shares bit 31). Bit 0 belongs to the root's proximal
        // body, the root's hinge parent.
        let mut next = 1;
        let own: Vec<Option<u32>> = (0..n)
            .map(|m| {
                (is_parent[m] && next < Self::SHARED).then(|| {
                    next += 1;
                    next - 1
                })
            })
            .collect();
        let distal = (0..n)
            .map(|m| {
                let member = parent(m).map_or(0, |p| own[p].unwrap_or(Self::SHARED));
                let filter = own[m].map_or(Group::ALL, |bit| Group::ALL & !Self::bits(bit));
                InteractionGroups::new(Self::bits(member), filter, InteractionTestMode::And)
            })
            .collect();
        HingeGroups { distal }
    }

    fn bits(bit: u32) -> Group {
        Group::from_bits_retain(1 << bit)
    }

    /// The root's proximal body: it has no parent (shared bit) and filters out bit 0 (the
    /// root's distal body).
    fn root_proximal(&self) -> InteractionGroups {
        InteractionGroups::new(
            Self::bits(Self::SHARED),
            Group::ALL & !Self::bits(0),
            InteractionTestMode::And,
        )
    }

    /// Module `m`'s distal body.
    fn distal(&self, m: usize) -> InteractionGroups {
        self.distal[m]
    }
}

/// Child `c` (in `slot` of `p`) as (origin, rotation) in the frame of `p`'s distal body.
fn child_frame_in_distal(layout: &Layout, p: usize, c: usize, slot: usize) -> (V3, Rot) {
    let pf = &layout.frames[p];
    let cf = &layout.frames[c];
    let rel_rot = pf.rot.transpose().mul(&cf.rot);
    (sub(SITES[slot], HINGE), rel_rot)
}

#[cfg(test)]
mod version_tests {
    use super::*;
    use modbots_common::MODEL_VERSION;

    #[test]
    fn the_last_simulated_version_is_this_builds_model() {
        assert_eq!(SOLVERS.last().map(|s| s.0), Some(MODEL_VERSION));
        assert_eq!(Solver::of(ModelVersion::CURRENT), Some(Solver::MODEL));
        assert_eq!(
            Variant::of_model(ModelVersion::CURRENT),
            Some(Variant::MODEL)
        );
        assert_eq!(Variant::of_model(ModelVersion(0)), None);
        assert_eq!(Variant::of_model(ModelVersion(MODEL_VERSION + 1)), None);
        assert_eq!(
            simulated_versions().collect::<Vec<_>>(),
            (1..=MODEL_VERSION).map(ModelVersion).collect::<Vec<_>>()
        );
    }
}
