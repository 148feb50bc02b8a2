//! MJCF (MuJoCo's model format) of an expressed body (`docs/export.md`).
//!
//! The body tree: the root's proximal half is a free body; every module's distal half is a
//! child body of its proximal half, at the hinge point, with a hinge about its x axis limited
//! to ±90°; a child module's proximal half is a child body of its parent's distal half with no
//! joint, so MuJoCo welds the two as the original's fixed attachment does. MuJoCo's default
//! contact filter (`filterparent`, by weld) then drops exactly the pairs the rapier model
//! drops: each hinge's two sides. Every box is a geom with its mass, so MuJoCo derives each
//! half's inertia from its uniform boxes, as PhysX did.

use super::{Assembly, Piece, Placed, distal_pieces, proximal_pieces, triple};
use crate::geometry::HINGE;
use crate::model::{DAMPING, FLOOR_FRICTION, GRAVITY, LIMIT, MODULE_FRICTION, STIFFNESS};
use crate::prune::FLOOR_Y;
use modbots_common::model::ModelVersion;
use modbots_common::{EvalSettings, Genome};
use std::fmt::Write;

/// The floor's friction in MuJoCo, which combines two geoms' friction by their maximum where
/// rapier (here) takes the mean: the mean of floor and module (0.8) against a floor, and the
/// modules' own 0.6 between modules, as in the rapier model.
fn floor_friction() -> f32 {
    let floor = (FLOOR_FRICTION + MODULE_FRICTION) / 2.0;
    debug_assert!(
        floor >= MODULE_FRICTION,
        "max(floor, module) must be the floor's"
    );
    floor
}

/// The MJCF of `genome`'s expressed body at neutral pose, its floor and its drives, with the
/// time step of `settings`.
///
/// Names: module `i` (its DFS index, as in traces) is body `m{i}` (proximal half) and
/// `m{i}_distal`, joint and position actuator `m{i}_hinge`, geoms `m{i}_cube` and so on. A
/// driver sets actuator `m{i}_hinge`'s control to the trace's `target_angle` of module `i`.
pub fn mjcf(genome: &Genome, settings: &EvalSettings) -> String {
    let assembly = Assembly::new(genome);
    let mut out = String::new();
    let w = &mut out;
    let _ = writeln!(w, r#"<mujoco model="modbots">"#);
    let _ = writeln!(
        w,
        "  <!-- written by modbots {} ({}): {} of the genome's {} modules expressed, at neutral \
         pose, in the paper's units; see docs/export.md -->",
        env!("CARGO_PKG_VERSION"),
        ModelVersion::CURRENT,
        assembly.modules.len(),
        assembly.genome_modules
    );
    let _ = writeln!(
        w,
        r#"  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>"#
    );
    let _ = writeln!(
        w,
        r#"  <option timestep="{}" gravity="0 {GRAVITY} 0" integrator="implicitfast"/>"#,
        settings.physics_step
    );
    let _ = writeln!(w, "  <default>");
    let _ = writeln!(
        w,
        r#"    <geom type="box" friction="{MODULE_FRICTION} 0 0" condim="3"/>"#
    );
    let _ = writeln!(
        w,
        r#"    <joint type="hinge" pos="0 0 0" axis="1 0 0" range="{} {LIMIT}"/>"#,
        -LIMIT
    );
    let _ = writeln!(w, r#"    <position kp="{STIFFNESS}" kv="{DAMPING}"/>"#);
    let _ = writeln!(w, "  </default>");
    let _ = writeln!(w, "  <worldbody>");
    let _ = writeln!(
        w,
        r#"    <geom name="floor" type="plane" size="0 0 1" pos="0 {FLOOR_Y} 0" zaxis="0 1 0" friction="{} 0 0"/>"#,
        floor_friction()
    );
    module(w, &assembly, assembly.root(), 2);
    let _ = writeln!(w, "  </worldbody>");
    let _ = writeln!(w, "  <actuator>");
    for m in &assembly.modules {
        let _ = writeln!(
            w,
            r#"    <position name="m{i}_hinge" joint="m{i}_hinge"/>"#,
            i = m.index
        );
    }
    let _ = writeln!(w, "  </actuator>");
    let _ = writeln!(w, "</mujoco>");
    out
}

/// Module `m`'s two bodies and, inside the distal one, its children's.
fn module(w: &mut String, assembly: &Assembly, m: &Placed, depth: usize) {
    let pad = "  ".repeat(depth);
    let i = m.index;
    let [qw, qx, qy, qz] = m.rot.quaternion();
    let _ = writeln!(
        w,
        r#"{pad}<body name="m{i}" pos="{}" quat="{qw} {qx} {qy} {qz}">"#,
        triple(m.origin)
    );
    if m.parent.is_none() {
        let _ = writeln!(w, r#"{pad}  <freejoint name="root"/>"#);
    }
    geoms(w, &pad, i, &proximal_pieces());
    let _ = writeln!(
        w,
        r#"{pad}  <body name="m{i}_distal" pos="{}">"#,
        triple(HINGE)
    );
    let _ = writeln!(w, r#"{pad}    <joint name="m{i}_hinge"/>"#);
    geoms(w, &format!("{pad}  "), i, &distal_pieces());
    for child in assembly.children(i) {
        module(w, assembly, child, depth + 2);
    }
    let _ = writeln!(w, "{pad}  </body>");
    let _ = writeln!(w, "{pad}</body>");
}

fn geoms(w: &mut String, pad: &str, i: usize, pieces: &[Piece]) {
    for p in pieces {
        let _ = writeln!(
            w,
            r#"{pad}  <geom name="m{i}_{}" pos="{}" size="{}" mass="{}"/>"#,
            p.name,
            triple(p.shape.centre),
            triple(p.shape.half),
            p.mass
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::ControllerKind;
    use modbots_common::body::{Angle, Body, TreeNode};
    use modbots_common::rng::{Rng, Stream};

    #[test]
    fn friction_pairs_reproduce_the_rapier_model_s() {
        // MuJoCo: max. Rapier: mean.
        let f = floor_friction();
        assert_eq!(
            f.max(MODULE_FRICTION),
            (FLOOR_FRICTION + MODULE_FRICTION) / 2.0
        );
        assert_eq!(MODULE_FRICTION.max(MODULE_FRICTION), MODULE_FRICTION);
    }

    #[test]
    fn a_two_module_body_nests_the_child_in_the_root_s_distal_half() {
        let mut root = TreeNode::leaf(Angle::D0, ());
        root.children[0] = Some(Box::new(TreeNode::leaf(Angle::D90, ())));
        let mut rng = Rng::new(1, Stream::Initial { individual: 0 });
        let genome =
            Genome::with_random_controllers(ControllerKind::Sine, Body::from_tree(root), &mut rng);
        let xml = mjcf(&genome, &EvalSettings::default());
        let root_distal = xml.find(r#"<body name="m0_distal""#).unwrap();
        let child = xml.find(r#"<body name="m1" "#).unwrap();
        assert!(root_distal < child, "{xml}");
        // The child's frame: the top site, 0.32 beyond the hinge point.
        assert!(
            xml.contains(r#"<body name="m1" pos="0 0.32000000000000006 0""#),
            "{xml}"
        );
        assert_eq!(xml.matches("<freejoint").count(), 1);
        assert_eq!(xml.matches(r#"<joint name="#).count(), 2);
        assert_eq!(xml.matches("<position name=").count(), 2);
        assert_eq!(xml.matches(" mass=").count(), 10);
    }
}
