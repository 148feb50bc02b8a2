//! Collision pruning at spawn (`docs/reference.md` §6.5, as decided).
//!
//! Scanning breadth-first modules from the last back to index 1 (the root is never tested), a
//! module is dropped, with its whole gene subtree, when one of its top plate, side plates or
//! cube has its lowest point at or below the floor, or overlaps any box of another module that
//! has not been dropped. Deeper modules therefore lose against those closer to the root. The
//! genome keeps every gene; only the expressed body shrinks.

use crate::geometry::BoxShape;
use crate::layout::Layout;

/// The floor's height.
pub const FLOOR_Y: f64 = -3.0;

/// Two boxes overlap when their intersection is deeper than this on every axis. Positions are
/// exact sums of the geometry table, so touching faces differ by rounding only (≪ 1e-9); real
/// overlaps of the module geometry are at least millimetres deep.
pub const OVERLAP_TOLERANCE: f64 = 1e-9;

/// Whether two axis-aligned boxes overlap with positive extent on all three axes.
pub fn overlaps(a: &BoxShape, b: &BoxShape) -> bool {
    (0..3).all(|k| {
        let lo = f64::max(a.centre[k] - a.half[k], b.centre[k] - b.half[k]);
        let hi = f64::min(a.centre[k] + a.half[k], b.centre[k] + b.half[k]);
        hi - lo > OVERLAP_TOLERANCE
    })
}

/// A box is in the floor when its true lowest point is at or below it.
pub fn in_floor(b: &BoxShape) -> bool {
    b.centre[1] - b.half[1] <= FLOOR_Y
}

/// Which modules are expressed (by DFS index). The root always is.
pub fn expressed(layout: &Layout) -> Vec<bool> {
    let n = layout.len();
    let boxes: Vec<[BoxShape; 5]> = (0..n).map(|i| layout.boxes(i)).collect();
    let mut present = vec![true; n];
    for &m in layout.breadth_first.iter().skip(1).rev() {
        if !present[m] {
            continue;
        }
        // Tested: cube, top plate, +x plate, −x plate (not the parent plate, which sits on the
        // parent's face).
        let tested = [&boxes[m][1], &boxes[m][2], &boxes[m][3], &boxes[m][4]];
        let hit = tested.iter().any(|b| {
            in_floor(b)
                || (0..n).any(|o| o != m && present[o] && boxes[o].iter().any(|ob| overlaps(b, ob)))
        });
        if hit {
            for d in layout.subtree(m) {
                present[d] = false;
            }
        }
    }
    present
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::body::{Angle, Body, TreeNode};

    fn leaf() -> Box<TreeNode<()>> {
        Box::new(TreeNode::leaf(Angle::D0, ()))
    }

    #[test]
    fn touching_is_not_overlap() {
        let a = BoxShape {
            centre: [0.0, 0.0, 0.0],
            half: [0.5, 0.5, 0.5],
        };
        let b = BoxShape {
            centre: [1.0, 0.0, 0.0],
            half: [0.5, 0.5, 0.5],
        };
        assert!(!overlaps(&a, &b));
        let c = BoxShape {
            centre: [0.99, 0.0, 0.0],
            half: [0.5, 0.5, 0.5],
        };
        assert!(overlaps(&a, &c));
    }

    #[test]
    fn adjacent_modules_never_overlap() {
        // A full two-level tree: every module has three children.
        let mut root = TreeNode::leaf(Angle::D0, ());
        for s in 0..3 {
            let mut c = TreeNode::leaf(Angle::D90, ());
            c.children[0] = Some(leaf());
            root.children[s] = Some(Box::new(c));
        }
        let layout = Layout::new(&Body::from_tree(root));
        for i in 0..layout.len() {
            if let Some((p, _)) = layout.parent[i] {
                for a in layout.boxes(i) {
                    for b in layout.boxes(p) {
                        assert!(!overlaps(&a, &b), "module {i} overlaps its parent {p}");
                    }
                }
            }
        }
    }
}
