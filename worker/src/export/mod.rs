//! The expressed body of a genome for other simulators: MJCF for MuJoCo ([`mjcf`]) and URDF for
//! ROS and Isaac ([`urdf`]), in the paper's units (`docs/export.md`).
//!
//! Both are written from one [`Assembly`]: the modules that survive pruning, at neutral pose,
//! as a tree of the original's two halves per module. The geometry, the masses and the pruning
//! are the worker's own ([`crate::geometry`], [`crate::layout`], [`crate::prune`]), so an
//! exported body is the body an evaluation simulates, not a second description of it.
//!
//! The halves are the original's, not the rapier model's compound bodies: a child's proximal
//! half is its own body, rigidly attached to its parent's distal half (MJCF: a body without a
//! joint; URDF: a fixed joint). Each half's mass properties are those of its uniform boxes,
//! which is what the rapier model sums per compound body, so the multibody is the same.

mod mjcf;
mod urdf;

pub use mjcf::mjcf;
pub use urdf::urdf;

use crate::geometry::{
    BoxShape, CUBE, FACE_PLATES, HINGE, PARENT_PLATE, Rot, V3, half_masses, sub,
};
use crate::layout::Layout;
use crate::prune;
use modbots_common::Genome;

/// One uniform box of a half, in that half's frame, with its mass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Piece {
    /// Its name within the module (`cube`, `top`, …).
    pub name: &'static str,
    /// Centre and half extents in the half's frame.
    pub shape: BoxShape,
    /// Its mass (the half's 5 shared by volume, as PhysX derives it from the prefab).
    pub mass: f64,
}

/// The proximal half's boxes in the module frame (origin at the parent-face attachment point).
pub fn proximal_pieces() -> [Piece; 2] {
    let [plate, cube] = half_masses([&PARENT_PLATE, &CUBE]);
    [
        Piece {
            name: "parent_plate",
            shape: PARENT_PLATE,
            mass: plate,
        },
        Piece {
            name: "cube",
            shape: CUBE,
            mass: cube,
        },
    ]
}

/// The distal half's boxes in the distal frame: the module frame moved to the hinge point, so
/// that the hinge is the frame's x axis.
pub fn distal_pieces() -> [Piece; 3] {
    let masses = half_masses([&FACE_PLATES[0], &FACE_PLATES[1], &FACE_PLATES[2]]);
    let names = ["top", "plus_x", "minus_x"];
    std::array::from_fn(|slot| Piece {
        name: names[slot],
        shape: BoxShape {
            centre: sub(FACE_PLATES[slot].centre, HINGE),
            half: FACE_PLATES[slot].half,
        },
        mass: masses[slot],
    })
}

/// One expressed module: where it hangs in the tree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placed {
    /// Its DFS index in the genome: the `module` of `modbots-worker eval --trace` and of the
    /// sensor CSV, and the number in every exported name.
    pub index: usize,
    /// Its parent's DFS index and the parent's slot it sits in (`None` for the root).
    pub parent: Option<(usize, usize)>,
    /// The module frame's origin in its parent's distal frame (the world for the root).
    pub origin: V3,
    /// The module frame's rotation in its parent's distal frame (the world for the root).
    pub rot: Rot,
}

/// The expressed modules of a genome at neutral pose, in DFS order (parents first).
#[derive(Debug, Clone, PartialEq)]
pub struct Assembly {
    /// The expressed modules.
    pub modules: Vec<Placed>,
    /// The genome's module count, pruned modules included.
    pub genome_modules: usize,
}

impl Assembly {
    /// Lays out and prunes `genome`'s body, as an evaluation does.
    pub fn new(genome: &Genome) -> Assembly {
        let layout = Layout::new(&genome.shape());
        let expressed = prune::expressed(&layout);
        let modules = (0..layout.len())
            .filter(|&m| expressed[m])
            .map(|m| {
                let frame = layout.frames[m];
                match layout.parent[m] {
                    None => Placed {
                        index: m,
                        parent: None,
                        origin: frame.origin,
                        rot: frame.rot,
                    },
                    Some((p, slot)) => Placed {
                        index: m,
                        parent: Some((p, slot)),
                        origin: sub(crate::geometry::SITES[slot], HINGE),
                        rot: layout.frames[p].rot.transpose().mul(&frame.rot),
                    },
                }
            })
            .collect();
        Assembly {
            modules,
            genome_modules: layout.len(),
        }
    }

    /// The root module.
    pub fn root(&self) -> &Placed {
        &self.modules[0]
    }

    /// The expressed children of module `index`, in slot order.
    pub fn children(&self, index: usize) -> impl Iterator<Item = &Placed> {
        let mut kids: Vec<&Placed> = self
            .modules
            .iter()
            .filter(|m| m.parent.map(|p| p.0) == Some(index))
            .collect();
        kids.sort_by_key(|m| m.parent.map(|p| p.1));
        kids.into_iter()
    }
}

/// The mass, centre of mass and inertia tensor about that centre of a set of uniform boxes, in
/// their common frame (parallel-axis theorem). For formats that, unlike MJCF, do not derive
/// inertia from geometry.
pub fn mass_properties(pieces: &[Piece]) -> (f64, V3, [[f64; 3]; 3]) {
    let mass: f64 = pieces.iter().map(|p| p.mass).sum();
    let mut com = [0.0; 3];
    for p in pieces {
        for (k, c) in com.iter_mut().enumerate() {
            *c += p.mass * p.shape.centre[k] / mass;
        }
    }
    let mut inertia = [[0.0; 3]; 3];
    for p in pieces {
        let h = p.shape.half;
        // A uniform box of half extents h: m/3 (h_j² + h_k²) about its centre.
        let own = [
            p.mass / 3.0 * (h[1] * h[1] + h[2] * h[2]),
            p.mass / 3.0 * (h[0] * h[0] + h[2] * h[2]),
            p.mass / 3.0 * (h[0] * h[0] + h[1] * h[1]),
        ];
        let d = sub(p.shape.centre, com);
        let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        for i in 0..3 {
            for j in 0..3 {
                let diagonal = if i == j { own[i] + p.mass * dd } else { 0.0 };
                inertia[i][j] += diagonal - p.mass * d[i] * d[j];
            }
        }
    }
    (mass, com, inertia)
}

/// "x y z" with every number as Rust writes an f64 (the shortest text that reads back as the
/// same number), so that the exported geometry is the layout's to the last bit.
pub(crate) fn triple(a: V3) -> String {
    format!("{} {} {}", a[0], a[1], a[2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::ControllerKind;
    use modbots_common::body::InitialBody;
    use modbots_common::rng::{Rng, Stream};

    fn genome(k: u64) -> Genome {
        let mut rng = Rng::new(1, Stream::Initial { individual: k });
        Genome::random(ControllerKind::Sine, &InitialBody::default(), &mut rng)
    }

    #[test]
    fn a_module_weighs_ten_and_its_halves_five() {
        let p: f64 = proximal_pieces().iter().map(|p| p.mass).sum();
        let d: f64 = distal_pieces().iter().map(|p| p.mass).sum();
        assert!(
            (p - 5.0).abs() < 1e-12 && (d - 5.0).abs() < 1e-12,
            "{p} {d}"
        );
    }

    #[test]
    fn the_assembly_holds_the_expressed_modules_parents_first() {
        for k in 0..20 {
            let g = genome(k);
            let a = Assembly::new(&g);
            let layout = Layout::new(&g.shape());
            let expressed = prune::expressed(&layout);
            let want: Vec<usize> = (0..layout.len()).filter(|&m| expressed[m]).collect();
            let got: Vec<usize> = a.modules.iter().map(|m| m.index).collect();
            assert_eq!(got, want);
            assert_eq!(a.genome_modules, g.module_count());
            for (i, m) in a.modules.iter().enumerate() {
                if let Some((p, _)) = m.parent {
                    assert!(a.modules[..i].iter().any(|q| q.index == p));
                }
            }
            let children: usize = a.modules.iter().map(|m| a.children(m.index).count()).sum();
            assert_eq!(children, a.modules.len() - 1);
        }
    }

    #[test]
    fn mass_properties_of_one_box_and_of_two_halves() {
        let one = Piece {
            name: "b",
            shape: BoxShape {
                centre: [1.0, 2.0, 3.0],
                half: [0.5, 1.0, 1.5],
            },
            mass: 6.0,
        };
        let (m, com, i) = mass_properties(&[one]);
        assert_eq!((m, com), (6.0, [1.0, 2.0, 3.0]));
        // m/12 (b² + c²) with full lengths 2, 3: 6/12 · 13 = 6.5.
        assert!((i[0][0] - 6.5).abs() < 1e-12 && i[0][1] == 0.0, "{i:?}");
        // Two unit masses at ±1 on x (point-like boxes): 2 about y and z, 0 about x.
        let point = |x: f64| Piece {
            name: "p",
            shape: BoxShape {
                centre: [x, 0.0, 0.0],
                half: [0.0; 3],
            },
            mass: 1.0,
        };
        let (_, com, i) = mass_properties(&[point(-1.0), point(1.0)]);
        assert_eq!(com, [0.0; 3]);
        assert_eq!((i[0][0], i[1][1], i[2][2]), (0.0, 2.0, 2.0));
    }
}
