//! Pruning and sensors on the model `eval` uses, against hand-computed cases.

use modbots_common::body::{Angle, Body, TreeNode};
use modbots_common::controller::sine::SineParams;
use modbots_common::{EvalSettings, Genome};
use modbots_worker::episode::evaluate;
use modbots_worker::layout::Layout;
use modbots_worker::model::Robot;
use modbots_worker::prune;
use modbots_worker::sensors::{ATTACHED_READING, FaceRays};

/// A chain through one slot: `angles[0]` is the root's angle, `angles[k]` the k-th module's.
fn chain(slot: usize, angles: &[Angle]) -> TreeNode<()> {
    let mut node: Option<TreeNode<()>> = None;
    for &a in angles.iter().rev() {
        let mut m = TreeNode::leaf(a, ());
        if let Some(child) = node {
            m.children[slot] = Some(Box::new(child));
        }
        node = Some(m);
    }
    node.unwrap()
}

fn expressed(tree: TreeNode<()>) -> Vec<usize> {
    let layout = Layout::new(&Body::from_tree(tree));
    let e = prune::expressed(&layout);
    (0..e.len()).filter(|&i| e[i]).collect()
}

fn sine(tree: TreeNode<()>) -> Genome {
    let still = SineParams {
        amplitude: 0.0,
        phase: 0.0,
        offset: 0.0,
    };
    Genome::Sine {
        body: Body::from_tree(tree).map_locals(|_, ()| still),
    }
}

/// Four turns through +x side slots (angle 0) trace a square: module 4's frame lands on the
/// root's own frame origin, so module 4 (breadth-first last) overlaps the root and is dropped,
/// with its subtree; modules 1–3 never overlap anything. (Hand computation: each +x turn at
/// angle 0 rotates the long axis by −90° about the parent's z, and the site offsets
/// (0.395, 0.674) close the square exactly at the origin.)
#[test]
fn a_body_folding_back_into_itself_loses_exactly_the_overlapping_branch() {
    let d = Angle::D0;
    assert_eq!(expressed(chain(1, &[d, d, d, d])), vec![0, 1, 2, 3]);
    assert_eq!(expressed(chain(1, &[d, d, d, d, d])), vec![0, 1, 2, 3]);
    // Module 4 with its own top child: both leave the expressed body, the genome keeps them.
    let mut tree = chain(1, &[d, d, d, d, d]);
    let mut m = &mut tree;
    for _ in 0..4 {
        m = m.children[1].as_mut().unwrap();
    }
    m.children[0] = Some(Box::new(TreeNode::leaf(d, ())));
    let g = sine(tree);
    assert_eq!(g.module_count(), 6);
    let r = evaluate(&g, &EvalSettings::default());
    assert_eq!(r.expressed, vec![0, 1, 2, 3]);
    assert_eq!(r.genome_modules, 6);
}

/// At root +x, angle 270 turns the child's +x axis to world −y; its +x child and that one's
/// top chain point straight down from y ≈ 0. The third module down reaches below y = −3 and is
/// dropped (its cube spans y −2.63…−3.41); the second ends at −2.53 and stays.
#[test]
fn a_branch_through_the_floor_is_pruned() {
    let mut root = TreeNode::leaf(Angle::D0, ());
    let mut a = TreeNode::leaf(Angle::D270, ());
    a.children[1] = Some(Box::new(chain(0, &[Angle::D0, Angle::D0, Angle::D0])));
    root.children[1] = Some(Box::new(a));
    assert_eq!(expressed(root.clone()), vec![0, 1, 2, 3]);
    let layout = Layout::new(&Body::from_tree(root));
    let lowest = |i: usize| {
        layout.boxes(i)[1..]
            .iter()
            .map(|b| b.centre[1] - b.half[1])
            .fold(f64::MAX, f64::min)
    };
    assert!(
        lowest(3) > -3.0 && lowest(4) <= -3.0,
        "{} {}",
        lowest(3),
        lowest(4)
    );
}

#[test]
fn the_root_is_never_pruned_and_legal_bodies_keep_everything() {
    let d = Angle::D0;
    assert_eq!(expressed(TreeNode::leaf(d, ())), vec![0]);
    // A straight top chain and a star: no overlaps.
    assert_eq!(expressed(chain(0, &[d; 6])), (0..6).collect::<Vec<_>>());
    let mut star = TreeNode::leaf(d, ());
    for s in 0..3 {
        star.children[s] = Some(Box::new(chain(0, &[Angle::D90, d])));
    }
    assert_eq!(expressed(star), (0..7).collect::<Vec<_>>());
}

/// At spawn: a face carrying a child reads the constant ≈ 0.099; a face toward the sky reads
/// −1; a face toward the floor reads its ray origin's height above the floor.
#[test]
fn sensors_read_attachment_sky_and_floor() {
    // Root +x child at angle 270 (its +x face looks down, its −x face up), with a +x child of
    // its own pointing down whose top face looks at the floor.
    let mut root = TreeNode::leaf(Angle::D0, ());
    let mut a = TreeNode::leaf(Angle::D270, ());
    a.children[1] = Some(Box::new(TreeNode::leaf(Angle::D0, ())));
    root.children[1] = Some(Box::new(a));
    let body = Body::from_tree(root);
    let layout = Layout::new(&body);
    let e = prune::expressed(&layout);
    assert!(e.iter().all(|&x| x));
    let robot = Robot::build(&layout, &e, &EvalSettings::default());
    let mut readings = vec![[0.0; 3]; 3];
    FaceRays::default().read(&robot, &mut readings);

    assert!((ATTACHED_READING - 0.099).abs() < 1e-12);
    assert_eq!(readings[0][1], ATTACHED_READING, "root +x carries module 1");
    assert_eq!(
        readings[1][1], ATTACHED_READING,
        "module 1's +x carries module 2"
    );
    assert_eq!(
        readings[0][0], -1.0,
        "root top face looks along world +z at nothing"
    );
    assert_eq!(readings[1][2], -1.0, "module 1's −x face looks at the sky");
    // Module 2's top face looks straight down: origin 0.1 inside the face.
    let origin = layout.frames[2].point([0.0, 1.074 - 0.1, 0.0]);
    let height = origin[1] + 3.0;
    assert!(
        (readings[2][0] - height).abs() < 1e-4,
        "{} vs {height}",
        readings[2][0]
    );
}
