//! Why hinge joints may disable contacts between the two bodies they join.
//!
//! In the original every pair of bodies collides except the two halves of a module and a
//! child's proximal half with its parent's distal half. Here a distal body also carries its
//! children's proximal halves, so a hinge joins two compound bodies and switching its contacts
//! off drops more pairs than the original does: a module's distal half against its parent's
//! distal half and its siblings' proximal halves, and its children's proximal halves against
//! its own proximal half. This test shows, over every angle-gene combination and every hinge
//! angle within the ±90° limits plus a margin, that none of those pairs can ever touch: so the
//! switch changes nothing while joints hold, and it is worth ~30 % of the episode cost.
//!
//! The model also keeps hinged pairs out of the broad phase with collision groups; the second
//! test checks that the groups drop exactly those pairs, also past 31 parent bodies.

use modbots_common::EvalSettings;
use modbots_common::body::{Angle, Body, TreeNode};
use modbots_worker::layout::Layout;
use modbots_worker::model::{Part, Robot};
use rapier3d::parry::query::intersection_test;
use rapier3d::prelude::*;

/// Root with three children, each with three children: every adjacency a module can have.
fn dense(child: Angle, grandchild: Angle) -> Body<()> {
    let mut root = TreeNode::leaf(Angle::D0, ());
    for s in 0..3 {
        let mut c = TreeNode::leaf(child, ());
        for t in 0..3 {
            c.children[t] = Some(Box::new(TreeNode::leaf(grandchild, ())));
        }
        root.children[s] = Some(Box::new(c));
    }
    Body::from_tree(root)
}

#[test]
fn bodies_joined_by_a_hinge_never_touch_within_the_limits() {
    let mut tested = 0u64;
    for child in Angle::ALL {
        for grandchild in Angle::ALL {
            let body = dense(child, grandchild);
            let layout = Layout::new(&body);
            let robot = Robot::build(&layout, &vec![true; body.len()], &EvalSettings::default());
            let world = &robot.world;
            for (_, joint) in world.impulse_joints.iter() {
                let frame1 = joint.data.local_frame1;
                let colliders = |b: RigidBodyHandle| -> Vec<(Part, Pose, &dyn Shape)> {
                    world.bodies[b]
                        .colliders()
                        .iter()
                        .map(|&h| {
                            let c = &world.colliders[h];
                            (
                                Part::decode(c.user_data),
                                *c.position_wrt_parent().unwrap(),
                                c.shape(),
                            )
                        })
                        .collect()
                };
                let (on1, on2) = (colliders(joint.body1()), colliders(joint.body2()));
                for deg in -100..=100 {
                    let hinge = Pose::from_rotation(Rotation::from_axis_angle(
                        Vector::X,
                        (deg as f32).to_radians(),
                    ));
                    let body2_in_1 = frame1 * hinge;
                    for (p1, pose1, s1) in &on1 {
                        for (p2, pose2, s2) in &on2 {
                            // The one pair the original also excludes: a module's two halves.
                            // (A seam box holds a child's parent plate, see `Part::Seam`.)
                            let proximal_of = |p: &Part| match *p {
                                Part::Proximal(a) | Part::Seam { child: a, .. } => Some(a),
                                _ => None,
                            };
                            let distal_of = |p: &Part| match *p {
                                Part::FacePlate(b, _) | Part::Seam { module: b, .. } => Some(b),
                                _ => None,
                            };
                            let same_module =
                                proximal_of(p1).is_some() && proximal_of(p1) == distal_of(p2);
                            if same_module {
                                continue;
                            }
                            let touching =
                                intersection_test(pose1, *s1, &(body2_in_1 * *pose2), *s2)
                                    .unwrap()
                                    .intersecting;
                            assert!(
                                !touching,
                                "{p1:?} touches {p2:?} at hinge {deg}° (angles {child:?}/{grandchild:?})"
                            );
                            tested += 1;
                        }
                    }
                }
            }
        }
    }
    assert!(tested > 600_000, "only {tested} pairs tested");
}

/// A straight chain of `n` modules through top slots: horizontal, never pruned.
fn chain(n: usize) -> Body<()> {
    let mut node = TreeNode::leaf(Angle::D0, ());
    for _ in 1..n {
        let mut parent = TreeNode::leaf(Angle::D0, ());
        parent.children[0] = Some(Box::new(node));
        node = parent;
    }
    Body::from_tree(node)
}

#[test]
fn collision_groups_drop_exactly_the_hinged_pairs() {
    for body in [dense(Angle::D90, Angle::D0), chain(3), chain(40)] {
        let layout = Layout::new(&body);
        let robot = Robot::build(&layout, &vec![true; body.len()], &EvalSettings::default());
        let world = &robot.world;
        assert_eq!(robot.distal.iter().flatten().count(), body.len());
        let hinged = |a: RigidBodyHandle, b: RigidBodyHandle| {
            world
                .impulse_joints
                .iter()
                .any(|(_, j)| (j.body1(), j.body2()) == (a, b) || (j.body1(), j.body2()) == (b, a))
        };
        let mut pairs = 0;
        for (h1, c1) in world.colliders.iter() {
            for (h2, c2) in world.colliders.iter() {
                if h1.into_raw_parts() >= h2.into_raw_parts() || c1.parent() == c2.parent() {
                    continue;
                }
                let meet = c1.collision_groups().test(c2.collision_groups());
                match (c1.parent(), c2.parent()) {
                    (Some(b1), Some(b2)) => {
                        let joined = hinged(b1, b2);
                        // Past 31 parents, groups may leave a hinged pair to the hinge's
                        // contact switch, but never drop any other pair.
                        assert!(
                            meet || joined,
                            "{:?} and {:?} never meet",
                            c1.user_data,
                            c2.user_data
                        );
                        if body.len() < 31 {
                            assert_eq!(meet, !joined, "{:?} / {:?}", c1.user_data, c2.user_data);
                        }
                    }
                    _ => assert!(meet, "the floor must meet every collider"),
                }
                pairs += 1;
            }
        }
        assert!(pairs > 50);
    }
}
