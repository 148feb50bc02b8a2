//! The robot's motion over an episode, for viewers (`modbots replay --gltf`): the boxes of every
//! rigid body in the body's frame, and every body's pose after each physics step. Plain numbers,
//! so writers of any format need nothing from rapier.

use crate::model::Robot;
use rapier3d::prelude::*;

/// A box of a body, in the body's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyBox {
    /// Half extents.
    pub half: [f32; 3],
    /// Centre, in the body's frame.
    pub translation: [f32; 3],
    /// Orientation in the body's frame, as a unit quaternion (x, y, z, w).
    pub rotation: [f32; 4],
}

/// A body's pose in the world: translation and unit quaternion (x, y, z, w).
pub type BodyPose = ([f32; 3], [f32; 4]);

/// The motion of one episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Motion {
    /// Each body's boxes (the root's proximal body first, then the distal bodies in DFS order).
    pub bodies: Vec<Vec<BodyBox>>,
    /// Simulated time of each frame, s: 0, then after every physics step.
    pub times: Vec<f32>,
    /// Each frame's body poses, in `bodies` order.
    pub frames: Vec<Vec<BodyPose>>,
}

fn pose_parts(p: &Pose) -> BodyPose {
    let (t, r) = (p.translation, p.rotation);
    ([t.x, t.y, t.z], [r.x, r.y, r.z, r.w])
}

impl Motion {
    /// Describes the bodies of `robot` (in `handles` order) and records their first frame.
    pub(crate) fn start(&mut self, robot: &Robot, handles: &[RigidBodyHandle]) {
        let world = &robot.world;
        self.bodies = handles
            .iter()
            .map(|&h| {
                world.bodies[h]
                    .colliders()
                    .iter()
                    .filter_map(|&c| {
                        let c = &world.colliders[c];
                        let cuboid = c.shape().as_cuboid()?;
                        let (translation, rotation) =
                            pose_parts(c.position_wrt_parent().unwrap_or(&Pose::IDENTITY));
                        let h = cuboid.half_extents;
                        Some(BodyBox {
                            half: [h.x, h.y, h.z],
                            translation,
                            rotation,
                        })
                    })
                    .collect()
            })
            .collect();
        self.record(robot, handles, 0.0);
    }

    /// Records the bodies' poses at time `t`.
    pub(crate) fn record(&mut self, robot: &Robot, handles: &[RigidBodyHandle], t: f64) {
        self.times.push(t as f32);
        self.frames.push(
            handles
                .iter()
                .map(|&h| pose_parts(robot.world.bodies[h].position()))
                .collect(),
        );
    }
}
