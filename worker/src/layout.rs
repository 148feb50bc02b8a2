//! The neutral pose of every module of a genome: pure geometry, no physics.
//!
//! The root's frame origin is at the world origin with orientation R_x(+90°), so its long axis
//! and hinge are horizontal (`docs/reference.md` §6.4). A child's frame origin sits at its parent's site point, with
//! orientation parent · site rotation · R_y(angle). Every hinge is at 0.

use crate::geometry::{BoxShape, CUBE, FACE_PLATES, PARENT_PLATE, Rot, SITES, V3, add};
use modbots_common::body::{Angle, Body};

/// One module's frame at neutral pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// World position of the frame origin (the parent-face attachment point).
    pub origin: V3,
    /// World orientation.
    pub rot: Rot,
}

impl Frame {
    /// A point given in this frame, in world coordinates.
    pub fn point(&self, local: V3) -> V3 {
        add(self.origin, self.rot.apply(local))
    }

    /// A box given in this frame, as a world axis-aligned box (exact at neutral pose).
    pub fn world_box(&self, b: &BoxShape) -> BoxShape {
        BoxShape {
            centre: self.point(b.centre),
            half: self.rot.apply_extents(b.half),
        }
    }
}

/// The neutral-pose layout of a whole genome body (unexpressed modules included).
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Frame of each module, by DFS index.
    pub frames: Vec<Frame>,
    /// Parent and slot of each module (None for the root).
    pub parent: Vec<Option<(usize, usize)>>,
    /// DFS indices in breadth-first order (root first, children in slot order).
    pub breadth_first: Vec<usize>,
}

/// R_y for a module angle gene.
fn angle_rot(a: Angle) -> Rot {
    Rot::y((a.degrees() / 90) as u8)
}

impl Layout {
    /// Lays out `body` at neutral pose.
    pub fn new<L>(body: &Body<L>) -> Layout {
        let modules = body.modules();
        let mut frames = vec![
            Frame {
                origin: [0.0; 3],
                rot: Rot::X90
            };
            modules.len()
        ];
        let mut parent = vec![None; modules.len()];
        // DFS order lists parents before children, so one forward pass suffices.
        for (i, m) in modules.iter().enumerate() {
            for (slot, child) in m.children.iter().enumerate() {
                if let Some(c) = *child {
                    let p = frames[i];
                    frames[c] = Frame {
                        origin: p.point(SITES[slot]),
                        rot: p
                            .rot
                            .mul(&Rot::site(slot))
                            .mul(&angle_rot(modules[c].angle)),
                    };
                    parent[c] = Some((i, slot));
                }
            }
        }
        Layout {
            frames,
            parent,
            breadth_first: body.breadth_first(),
        }
    }

    /// Number of modules.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Always false: a body has its root.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The five boxes of module `i` in world coordinates, in the order parent plate, cube, top
    /// plate, +x plate, −x plate.
    pub fn boxes(&self, i: usize) -> [BoxShape; 5] {
        let f = &self.frames[i];
        [
            f.world_box(&PARENT_PLATE),
            f.world_box(&CUBE),
            f.world_box(&FACE_PLATES[0]),
            f.world_box(&FACE_PLATES[1]),
            f.world_box(&FACE_PLATES[2]),
        ]
    }

    /// Every module's gene subtree (itself included), by DFS index.
    pub fn subtree(&self, i: usize) -> Vec<usize> {
        let mut out = vec![i];
        let mut k = 0;
        while k < out.len() {
            let m = out[k];
            out.extend((0..self.len()).filter(|&c| self.parent[c].map(|p| p.0) == Some(m)));
            k += 1;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::body::TreeNode;

    #[test]
    fn a_top_chain_extends_along_world_z() {
        let mut root = TreeNode::leaf(Angle::D0, ());
        root.children[0] = Some(Box::new(TreeNode::leaf(Angle::D90, ())));
        let body = Body::from_tree(root);
        let l = Layout::new(&body);
        assert_eq!(l.frames[0].origin, [0.0, 0.0, 0.0]);
        assert_eq!(l.frames[1].origin, [0.0, 0.0, 1.074]);
        // The root's hinge axis is world x; its hinge point is 0.754 along world z.
        assert_eq!(l.frames[0].point(crate::geometry::HINGE), [0.0, 0.0, 0.754]);
        // Parent plate of module 1 sits 0.015 above the root's top plate: they do not touch.
        let top = l.boxes(0)[2];
        let plate = l.boxes(1)[0];
        let gap = (plate.centre[2] - plate.half[2]) - (top.centre[2] + top.half[2]);
        assert!((gap - 0.015).abs() < 1e-12, "gap {gap}");
    }

    #[test]
    fn side_children_point_along_the_hinge_axis() {
        let mut root = TreeNode::leaf(Angle::D0, ());
        root.children[1] = Some(Box::new(TreeNode::leaf(Angle::D0, ())));
        root.children[2] = Some(Box::new(TreeNode::leaf(Angle::D180, ())));
        let l = Layout::new(&Body::from_tree(root));
        // Root frame: x -> world x, y -> world z, z -> world -y.
        assert_eq!(l.frames[1].origin, [0.395, 0.002, 0.674]);
        assert_eq!(l.frames[1].rot.apply([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0]);
        assert_eq!(l.frames[2].rot.apply([0.0, 1.0, 0.0]), [-1.0, 0.0, 0.0]);
        assert_eq!(l.breadth_first, vec![0, 1, 2]);
        assert_eq!(l.subtree(0), vec![0, 1, 2]);
    }
}
