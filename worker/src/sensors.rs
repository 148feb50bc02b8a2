//! Face sensors (`docs/reference.md` §6.8): one ray per child face, from 0.1 inside the face along its outward
//! normal, unlimited range, hitting the floor and any robot collider.
//!
//! A ray skips only its own module's face plates (it starts inside one of them), never another
//! module's colliders. A face carrying an expressed child reads the constant distance to that
//! child's parent plate without a ray: the child is rigidly attached, so the reading cannot
//! change. A ray that hits nothing reads −1; absent and unexpressed modules read 0.

use crate::geometry::{HINGE, NORMALS, PARENT_PLATE, RAY_INSET, SITES, scale, sub};
use crate::model::{Part, Robot, v};
use modbots_common::controller::robot::Sensors;
use rapier3d::prelude::*;

/// The reading of a face that carries an expressed child: from the ray origin to the child's
/// parent plate (≈ 0.099).
pub const ATTACHED_READING: f64 = RAY_INSET + (PARENT_PLATE.centre[1] - PARENT_PLATE.half[1]);

/// Ray origins and directions of each slot, in a distal body's frame (computed once).
#[derive(Debug, Clone, Copy)]
pub struct FaceRays {
    origins: [Vector; 3],
    dirs: [Vector; 3],
}

impl Default for FaceRays {
    fn default() -> Self {
        let origin = |s: usize| sub(sub(SITES[s], HINGE), scale(NORMALS[s], RAY_INSET));
        FaceRays {
            origins: [0, 1, 2].map(|s| v(origin(s))),
            dirs: [0, 1, 2].map(|s| v(NORMALS[s])),
        }
    }
}

impl FaceRays {
    /// Reads every module's three faces into `out` (by DFS index; unexpressed modules read 0).
    pub fn read(&self, robot: &Robot, out: &mut [Sensors]) {
        let world = &robot.world;
        for (m, reading) in out.iter_mut().enumerate() {
            let Some(body) = robot.distal[m] else {
                *reading = [0.0; 3];
                continue;
            };
            let pose = world.bodies[body].position();
            for (slot, value) in reading.iter_mut().enumerate() {
                *value = if robot.occupied[m][slot] {
                    ATTACHED_READING
                } else {
                    let ray = Ray::new(
                        pose.transform_point(self.origins[slot]),
                        pose.rotation * self.dirs[slot],
                    );
                    let own_plate = |_: ColliderHandle, c: &Collider| !matches!(Part::decode(c.user_data), Part::FacePlate(k, _) | Part::Seam { module: k, .. } if k == m);
                    let filter = QueryFilter {
                        predicate: Some(&own_plate),
                        ..QueryFilter::default()
                    };
                    match world.cast_ray(&ray, Real::MAX, true, filter) {
                        Some((_, toi)) => f64::from(toi),
                        None => -1.0,
                    }
                };
            }
        }
    }
}
