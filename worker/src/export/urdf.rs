//! URDF (ROS, Isaac) of an expressed body (`docs/export.md`).
//!
//! Links are the original's halves: `m{i}` (proximal) and `m{i}_distal`, joined by the revolute
//! joint `m{i}_hinge`; a child's proximal link hangs from its parent's distal link by the fixed
//! joint `m{i}_attach`. A massless link `base` carries the root's spawn orientation (`m0_spawn`),
//! so the body is in the paper's frame (y up, floor at y = −3) at neutral pose. URDF has no
//! floor, gravity, contact friction or drive gains: `docs/export.md` says where they go.

use super::{Assembly, Piece, Placed, distal_pieces, mass_properties, proximal_pieces, triple};
use crate::geometry::{HINGE, Rot, V3};
use crate::model::{DAMPING, LIMIT, STIFFNESS};
use modbots_common::model::ModelVersion;
use modbots_common::{EvalSettings, Genome};
use std::fmt::Write;

/// Roll, pitch and yaw (URDF's fixed-axis x-y-z angles: R = Rz(yaw) · Ry(pitch) · Rx(roll)) of
/// a rotation by multiples of 90°. Every angle is a multiple of π/2, exact in f64.
fn rpy(r: &Rot) -> V3 {
    let m = r.0.map(|row| row.map(f64::from));
    if m[2][0].abs() < 1.0 {
        [
            m[2][1].atan2(m[2][2]),
            (-m[2][0]).asin(),
            m[1][0].atan2(m[0][0]),
        ]
    } else {
        // Pitch ±90°: only roll − yaw (or roll + yaw) is defined; yaw is taken as 0.
        [(-m[1][2]).atan2(m[1][1]), (-m[2][0]).asin(), 0.0]
    }
}

/// The largest torque the hinge drive asks for: targets lie within ±π (θ* = 2·atan(action)),
/// angles within the ±90° limits, and the two bodies' speeds within the angular speed cap.
fn effort(settings: &EvalSettings) -> f64 {
    let reach = std::f64::consts::PI + f64::from(LIMIT);
    f64::from(STIFFNESS) * reach + f64::from(DAMPING) * joint_speed(settings)
}

/// The fastest a hinge can turn: both its bodies are capped at the angular speed cap. Without
/// a cap (0) nothing bounds it, and the URDF says 1000 rad/s.
fn joint_speed(settings: &EvalSettings) -> f64 {
    if settings.angular_speed_cap > 0.0 {
        2.0 * settings.angular_speed_cap
    } else {
        1000.0
    }
}

/// The URDF of `genome`'s expressed body at neutral pose, with the limits of `settings`.
pub fn urdf(genome: &Genome, settings: &EvalSettings) -> String {
    let assembly = Assembly::new(genome);
    let mut out = String::new();
    let w = &mut out;
    let _ = writeln!(w, r#"<?xml version="1.0"?>"#);
    let _ = writeln!(w, r#"<robot name="modbots">"#);
    let _ = writeln!(
        w,
        "  <!-- written by modbots {} ({}): {} of the genome's {} modules expressed, at neutral \
         pose, in the paper's units (y up; the floor, not part of URDF, is the plane y = -3). \
         Each hinge is driven to its target by a position drive of stiffness {STIFFNESS} and \
         damping {DAMPING} per radian; see docs/export.md -->",
        env!("CARGO_PKG_VERSION"),
        ModelVersion::CURRENT,
        assembly.modules.len(),
        assembly.genome_modules
    );
    let _ = writeln!(w, r#"  <link name="base"/>"#);
    let root = assembly.root();
    joint(
        w,
        "m0_spawn",
        "fixed",
        "base",
        &format!("m{}", root.index),
        root.origin,
        &root.rot,
        None,
    );
    for m in &assembly.modules {
        module(w, m, settings);
    }
    let _ = writeln!(w, "</robot>");
    out
}

fn module(w: &mut String, m: &Placed, settings: &EvalSettings) {
    let i = m.index;
    link(w, &format!("m{i}"), i, &proximal_pieces());
    link(w, &format!("m{i}_distal"), i, &distal_pieces());
    joint(
        w,
        &format!("m{i}_hinge"),
        "revolute",
        &format!("m{i}"),
        &format!("m{i}_distal"),
        HINGE,
        &Rot::IDENTITY,
        Some(settings),
    );
    if let Some((p, _)) = m.parent {
        joint(
            w,
            &format!("m{i}_attach"),
            "fixed",
            &format!("m{p}_distal"),
            &format!("m{i}"),
            m.origin,
            &m.rot,
            None,
        );
    }
}

fn link(w: &mut String, name: &str, module: usize, pieces: &[Piece]) {
    let (mass, com, i) = mass_properties(pieces);
    let _ = writeln!(w, r#"  <link name="{name}">"#);
    let _ = writeln!(w, "    <inertial>");
    let _ = writeln!(w, r#"      <origin xyz="{}" rpy="0 0 0"/>"#, triple(com));
    let _ = writeln!(w, r#"      <mass value="{mass}"/>"#);
    let _ = writeln!(
        w,
        r#"      <inertia ixx="{}" ixy="{}" ixz="{}" iyy="{}" iyz="{}" izz="{}"/>"#,
        i[0][0], i[0][1], i[0][2], i[1][1], i[1][2], i[2][2]
    );
    let _ = writeln!(w, "    </inertial>");
    for p in pieces {
        let size = p.shape.half.map(|h| 2.0 * h);
        for element in ["visual", "collision"] {
            let _ = writeln!(
                w,
                r#"    <{element} name="m{module}_{}"><origin xyz="{}" rpy="0 0 0"/><geometry><box size="{}"/></geometry></{element}>"#,
                p.name,
                triple(p.shape.centre),
                triple(size)
            );
        }
    }
    let _ = writeln!(w, "  </link>");
}

#[allow(clippy::too_many_arguments)]
fn joint(
    w: &mut String,
    name: &str,
    kind: &str,
    parent: &str,
    child: &str,
    origin: V3,
    rot: &Rot,
    hinge: Option<&EvalSettings>,
) {
    let _ = writeln!(w, r#"  <joint name="{name}" type="{kind}">"#);
    let _ = writeln!(w, r#"    <parent link="{parent}"/>"#);
    let _ = writeln!(w, r#"    <child link="{child}"/>"#);
    let _ = writeln!(
        w,
        r#"    <origin xyz="{}" rpy="{}"/>"#,
        triple(origin),
        triple(rpy(rot))
    );
    if let Some(settings) = hinge {
        let _ = writeln!(w, r#"    <axis xyz="1 0 0"/>"#);
        let _ = writeln!(
            w,
            r#"    <limit lower="{}" upper="{}" effort="{}" velocity="{}"/>"#,
            -f64::from(LIMIT),
            f64::from(LIMIT),
            effort(settings),
            joint_speed(settings)
        );
        let _ = writeln!(w, r#"    <dynamics damping="0" friction="0"/>"#);
    }
    let _ = writeln!(w, "  </joint>");
}

#[cfg(test)]
mod tests {
    use super::*;

    /// R = Rz(yaw) · Ry(pitch) · Rx(roll), in f64.
    fn matrix([r, p, y]: V3) -> [[f64; 3]; 3] {
        let (sr, cr, sp, cp, sy, cy) = (r.sin(), r.cos(), p.sin(), p.cos(), y.sin(), y.cos());
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    }

    #[test]
    fn rpy_reproduces_all_24_rotations() {
        // Every signed permutation matrix with determinant +1.
        let perms = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        let mut seen = Vec::new();
        for perm in perms {
            for signs in 0..8 {
                let mut m = [[0i8; 3]; 3];
                for (row, &col) in perm.iter().enumerate() {
                    m[row][col] = if signs & (1 << row) == 0 { 1 } else { -1 };
                }
                let det = i32::from(m[0][0])
                    * (i32::from(m[1][1]) * i32::from(m[2][2])
                        - i32::from(m[1][2]) * i32::from(m[2][1]))
                    - i32::from(m[0][1])
                        * (i32::from(m[1][0]) * i32::from(m[2][2])
                            - i32::from(m[1][2]) * i32::from(m[2][0]))
                    + i32::from(m[0][2])
                        * (i32::from(m[1][0]) * i32::from(m[2][1])
                            - i32::from(m[1][1]) * i32::from(m[2][0]));
                if det == 1 {
                    seen.push(Rot(m));
                }
            }
        }
        assert_eq!(seen.len(), 24);
        for r in seen {
            let m = matrix(rpy(&r));
            for (i, row) in m.iter().enumerate() {
                for (j, &x) in row.iter().enumerate() {
                    assert!((x - f64::from(r.0[i][j])).abs() < 1e-12, "{r:?}: {m:?}");
                }
            }
        }
    }
}
