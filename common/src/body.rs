//! The body tree of a genome: EMeRGE module genes in depth-first pre-order.
//!
//! A body is stored flat, `modules[i]` being the module with depth-first pre-order index `i`
//! (the node, then its slot-0 subtree, then slot 1, then slot 2; the root is 0). That index is
//! what the simulator, the sensors, the centralized controller's binding and the JSON format all
//! speak of, so the invariant is kept at all times: anything that restructures a body rebuilds
//! it through [`Body::from_tree`].
//!
//! Every module carries a controller-specific payload `L` (sine parameters, a network, a copy
//! clone index, or nothing), so that body mutation moves controllers with their modules and a new
//! module can inherit its parent's.

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// The most modules a genome may have (the original's Unity arrays hold 50).
pub const MAX_MODULES: usize = 50;

/// Children slots of a module: the distal top face, then the +x and −x side faces.
pub const SLOTS: usize = 3;

/// A module's rotation about its own long axis (the normal of the parent face).
///
/// The root's angle is a gene like any other but has no physical effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Angle {
    /// 0°
    D0,
    /// 90°
    D90,
    /// 180°
    D180,
    /// 270°
    D270,
}

impl Angle {
    /// All four values, in increasing order.
    pub const ALL: [Angle; 4] = [Angle::D0, Angle::D90, Angle::D180, Angle::D270];

    /// The angle in degrees.
    pub fn degrees(self) -> u16 {
        match self {
            Angle::D0 => 0,
            Angle::D90 => 90,
            Angle::D180 => 180,
            Angle::D270 => 270,
        }
    }

    /// The angle for `degrees`, if it is one of the four allowed values.
    pub fn from_degrees(degrees: u16) -> Option<Angle> {
        Angle::ALL.into_iter().find(|a| a.degrees() == degrees)
    }

    /// A uniform draw from the four values.
    pub fn random(rng: &mut Rng) -> Angle {
        Angle::ALL[rng.below(4)]
    }

    /// A uniform draw from the three values other than `self`.
    pub fn random_other(self, rng: &mut Rng) -> Angle {
        let others: Vec<Angle> = Angle::ALL.into_iter().filter(|&a| a != self).collect();
        others[rng.below(3)]
    }
}

impl Serialize for Angle {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u16(self.degrees())
    }
}

impl<'de> Deserialize<'de> for Angle {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = f64::deserialize(d)?;
        let whole = v.fract() == 0.0 && (0.0..=360.0).contains(&v);
        whole
            .then(|| Angle::from_degrees(v as u16))
            .flatten()
            .ok_or_else(|| {
                serde::de::Error::custom(format!(
                    "angle must be 0, 90, 180 or 270 degrees, got {v}"
                ))
            })
    }
}

/// One module gene: its angle, its children (by DFS index) and its controller payload.
#[derive(Debug, Clone, PartialEq)]
pub struct Module<L> {
    /// Rotation about the module's long axis.
    pub angle: Angle,
    /// DFS indices of the children in slots top, +x, −x.
    pub children: [Option<usize>; SLOTS],
    /// The module's own controller parameters (or `()`).
    pub local: L,
}

/// A module subtree in owned, pointer form: the shape in which bodies are grown and mutated
/// before being flattened into DFS order.
#[derive(Debug, Clone, PartialEq)]
pub struct TreeNode<L> {
    /// Rotation about the module's long axis.
    pub angle: Angle,
    /// Children in slots top, +x, −x.
    pub children: [Option<Box<TreeNode<L>>>; SLOTS],
    /// The module's own controller parameters.
    pub local: L,
}

impl<L> TreeNode<L> {
    /// A module without children.
    pub fn leaf(angle: Angle, local: L) -> Self {
        TreeNode {
            angle,
            children: [None, None, None],
            local,
        }
    }

    /// Number of modules in this subtree.
    pub fn size(&self) -> usize {
        1 + self
            .children
            .iter()
            .flatten()
            .map(|c| c.size())
            .sum::<usize>()
    }
}

/// A body: module genes in depth-first pre-order, `modules[0]` the root.
#[derive(Debug, Clone, PartialEq)]
pub struct Body<L> {
    modules: Vec<Module<L>>,
}

impl<L> Body<L> {
    /// Flattens a tree into DFS pre-order.
    pub fn from_tree(root: TreeNode<L>) -> Self {
        fn walk<L>(node: TreeNode<L>, out: &mut Vec<Module<L>>) -> usize {
            let index = out.len();
            out.push(Module {
                angle: node.angle,
                children: [None; SLOTS],
                local: node.local,
            });
            for (slot, child) in node.children.into_iter().enumerate() {
                if let Some(child) = child {
                    let c = walk(*child, out);
                    out[index].children[slot] = Some(c);
                }
            }
            index
        }
        let mut modules = Vec::new();
        walk(root, &mut modules);
        Body { modules }
    }

    /// Builds a body from modules already in DFS pre-order. The caller (the decoder) must have
    /// checked the order with [`crate::validate`]; it is not re-checked here.
    pub(crate) fn from_modules_unchecked(modules: Vec<Module<L>>) -> Self {
        Body { modules }
    }

    /// The modules in DFS order.
    pub fn modules(&self) -> &[Module<L>] {
        &self.modules
    }

    /// The modules' payloads, mutable, in DFS order (the tree shape cannot be changed this way).
    pub fn locals_mut(&mut self) -> impl Iterator<Item = &mut L> {
        self.modules.iter_mut().map(|m| &mut m.local)
    }

    /// Genotype module count `n`, the root and unexpressed modules included.
    pub fn len(&self) -> usize {
        self.modules.len()
    }

    /// A body always has its root, so this is always `false`; provided for clippy's sake.
    pub fn is_empty(&self) -> bool {
        self.modules.is_empty()
    }

    /// Depth of the tree in modules (a lone root has depth 1).
    pub fn depth(&self) -> usize {
        fn walk<L>(b: &Body<L>, i: usize) -> usize {
            1 + b.modules[i]
                .children
                .iter()
                .flatten()
                .map(|&c| walk(b, c))
                .max()
                .unwrap_or(0)
        }
        walk(self, 0)
    }

    /// DFS indices in breadth-first order, children in slot order (the order pruning scans).
    pub fn breadth_first(&self) -> Vec<usize> {
        let mut order = vec![0];
        let mut head = 0;
        while head < order.len() {
            let i = order[head];
            head += 1;
            order.extend(self.modules[i].children.iter().flatten());
        }
        order
    }

    /// Replaces every payload, keeping the shape.
    pub fn map_locals<M>(self, mut f: impl FnMut(usize, L) -> M) -> Body<M> {
        Body {
            modules: self
                .modules
                .into_iter()
                .enumerate()
                .map(|(i, m)| Module {
                    angle: m.angle,
                    children: m.children,
                    local: f(i, m.local),
                })
                .collect(),
        }
    }
}

/// Parameters of the random initial body (`docs/reference.md` §2: `ind_depth = 5`,
/// `creation_mu = 0.75`, `creation_std = 0.35`, `force_interesting`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialBody {
    /// Levels of the tree, the root included.
    pub depth: u32,
    /// Mean of the normal draw compared against `d / depth`.
    pub mu: f64,
    /// Standard deviation of that draw.
    pub sd: f64,
    /// Bodies with fewer modules are redrawn.
    pub min_modules: usize,
}

impl Default for InitialBody {
    fn default() -> Self {
        InitialBody {
            depth: 5,
            mu: 0.75,
            sd: 0.35,
            min_modules: 3,
        }
    }
}

impl InitialBody {
    /// Rejects parameters under which no body could ever be accepted (rejection sampling would
    /// then never end), naming the field.
    pub fn check(&self) -> Result<(), String> {
        if !(2..=8).contains(&self.depth) {
            return Err(format!(
                "initial_body.depth must be 2..=8, got {}",
                self.depth
            ));
        }
        if !(self.mu.is_finite() && self.sd.is_finite() && self.sd > 0.0) {
            return Err(format!(
                "initial_body.mu must be finite and initial_body.sd finite and > 0, got {} and {}",
                self.mu, self.sd
            ));
        }
        let largest = (3usize.pow(self.depth) - 1) / 2;
        if self.min_modules < 1 || self.min_modules > largest.min(MAX_MODULES) {
            return Err(format!(
                "initial_body.min_modules must be 1..={}, got {}",
                largest.min(MAX_MODULES),
                self.min_modules
            ));
        }
        Ok(())
    }

    /// Draws a random body shape by rejection sampling (bodies under `min_modules` or over
    /// [`MAX_MODULES`] are redrawn). Each module's angle is uniform; payloads are made afterwards
    /// by the caller, so the shape draws are independent of the controller.
    pub fn sample_shape(&self, rng: &mut Rng) -> TreeNode<()> {
        fn grow(node: &mut TreeNode<()>, d: u32, p: &InitialBody, rng: &mut Rng) {
            if d == 0 {
                return;
            }
            for slot in 0..SLOTS {
                if rng.normal(p.mu, p.sd) < f64::from(d) / f64::from(p.depth) {
                    let mut child = TreeNode::leaf(Angle::random(rng), ());
                    grow(&mut child, d - 1, p, rng);
                    node.children[slot] = Some(Box::new(child));
                }
            }
        }
        loop {
            let mut root = TreeNode::leaf(Angle::random(rng), ());
            grow(&mut root, self.depth.saturating_sub(1), self, rng);
            let n = root.size();
            if n >= self.min_modules && n <= MAX_MODULES {
                return root;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn sample_sizes(draws: u64) -> Vec<usize> {
        let p = InitialBody::default();
        (0..draws)
            .map(|i| {
                let mut rng = Rng::new(2024, Stream::Initial { individual: i });
                p.sample_shape(&mut rng).size()
            })
            .collect()
    }

    /// `docs/reference.md` §2: after rejection, mean 6.126 and P(n = 3) = 15.05 % (analytic values).
    #[test]
    fn initial_body_sizes_match_the_reference_distribution() {
        let sizes = sample_sizes(100_000);
        let n = sizes.len() as f64;
        let mean = sizes.iter().sum::<usize>() as f64 / n;
        let share = |k: usize| sizes.iter().filter(|&&s| s == k).count() as f64 / n;
        assert!((mean - 6.126).abs() < 0.05, "mean body size {mean}");
        assert!((share(3) - 0.1505).abs() < 0.005, "P(n=3) = {}", share(3));
        // The rest of the reference table, with a 4-sigma binomial tolerance.
        let table = [
            (4, 0.1665),
            (5, 0.1614),
            (6, 0.1423),
            (7, 0.1165),
            (8, 0.0892),
            (10, 0.0435),
            (12, 0.0171),
        ];
        for (k, p) in table {
            let tol = 4.0 * (p * (1.0 - p) / n).sqrt();
            assert!((share(k) - p).abs() < tol, "P(n={k}) = {} vs {p}", share(k));
        }
        assert!(sizes.iter().all(|&s| (3..=MAX_MODULES).contains(&s)));
    }

    #[test]
    fn flattening_is_depth_first_preorder() {
        // root -> [a -> [c], None, b]
        let mut a = TreeNode::leaf(Angle::D90, 'a');
        a.children[0] = Some(Box::new(TreeNode::leaf(Angle::D0, 'c')));
        let mut root = TreeNode::leaf(Angle::D0, 'r');
        root.children[0] = Some(Box::new(a));
        root.children[2] = Some(Box::new(TreeNode::leaf(Angle::D270, 'b')));
        let body = Body::from_tree(root);
        let order: String = body.modules().iter().map(|m| m.local).collect();
        assert_eq!(order, "racb");
        assert_eq!(body.modules()[0].children, [Some(1), None, Some(3)]);
        assert_eq!(body.depth(), 3);
        assert_eq!(body.breadth_first(), vec![0, 1, 3, 2]);
    }
}
