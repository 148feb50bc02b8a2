//! The EMeRGE module's geometry (`docs/reference.md` §6.2), and exact 90° rotations.
//!
//! Module frame: origin at the parent-face attachment point, +y along the long axis toward the
//! top face, +x along the hinge axis. All numbers are the original prefab's, in its unit (a
//! module is about 1.07 long). Because every rotation in an assembled body at neutral pose is a
//! multiple of 90°, layout uses [`Rot`], a signed permutation matrix, so that positions are
//! exact sums of table values and touching faces stay touching.

/// A 3-vector in f64 (layout is computed in double precision and rounded once for rapier).
pub type V3 = [f64; 3];

/// An axis-aligned box in some frame: centre and half extents.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxShape {
    /// Centre in the frame.
    pub centre: V3,
    /// Half extents along the frame's axes.
    pub half: V3,
}

const fn cuboid(centre: V3, size: V3) -> BoxShape {
    BoxShape {
        centre,
        half: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0],
    }
}

/// The proximal half's parent plate (mass share by volume: 0.919 of 5).
pub const PARENT_PLATE: BoxShape = cuboid([0.002, 0.049, -0.002], [0.55, 0.10, 0.55]);
/// The proximal half's cube (mass share 4.081 of 5).
pub const CUBE: BoxShape = cuboid([0.002, 0.481, -0.002], [0.43, 0.781, 0.40]);
/// The distal half's face plates, in slot order: top (slot 0), +x side (1), −x side (2).
pub const FACE_PLATES: [BoxShape; 3] = [
    cuboid([0.0, 1.008, 0.0], [0.55, 0.10, 0.55]),
    cuboid([0.327, 0.674, -0.002], [0.10, 0.55, 0.55]),
    cuboid([-0.323, 0.674, -0.002], [0.10, 0.55, 0.55]),
];
/// The hinge axis passes through this point, parallel to x. It is the frame origin of the
/// distal body, and for the root the tracked point of the fitness.
pub const HINGE: V3 = [0.0, 0.754, 0.0];
/// Child attachment points of slots 0, 1, 2.
pub const SITES: [V3; 3] = [
    [0.0, 1.074, 0.0],
    [0.395, 0.674, -0.002],
    [-0.395, 0.674, -0.002],
];
/// Outward normals of the child faces (= the child's +y).
pub const NORMALS: [V3; 3] = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]];
/// Mass of each half.
pub const HALF_MASS: f64 = 5.0;
/// How far inside a face a sensor ray starts (inside the module's own face plate).
pub const RAY_INSET: f64 = 0.1;

/// Box volume.
pub fn volume(b: &BoxShape) -> f64 {
    8.0 * b.half[0] * b.half[1] * b.half[2]
}

/// Masses of the boxes of one half, proportional to volume (uniform density, as PhysX derives
/// them from the prefab).
pub fn half_masses<const N: usize>(boxes: [&BoxShape; N]) -> [f64; N] {
    let total: f64 = boxes.iter().map(|b| volume(b)).sum();
    boxes.map(|b| HALF_MASS * volume(b) / total)
}

/// A rotation by multiples of 90°: a signed permutation matrix, applied exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rot(pub [[i8; 3]; 3]);

impl Rot {
    /// No rotation.
    pub const IDENTITY: Rot = Rot([[1, 0, 0], [0, 1, 0], [0, 0, 1]]);
    /// R_x(+90°): y → z, z → −y (the root's orientation: long axis along world +z).
    pub const X90: Rot = Rot([[1, 0, 0], [0, 0, -1], [0, 1, 0]]);
    /// R_z(−90°): x → −y, y → x (slot 1's site rotation).
    pub const ZM90: Rot = Rot([[0, 1, 0], [-1, 0, 0], [0, 0, 1]]);
    /// R_z(+90°): x → y, y → −x (slot 2's site rotation).
    pub const Z90: Rot = Rot([[0, -1, 0], [1, 0, 0], [0, 0, 1]]);

    /// R_y by `quarter_turns` × 90° (right-handed: z → x for one turn).
    pub fn y(quarter_turns: u8) -> Rot {
        let one = Rot([[0, 0, 1], [0, 1, 0], [-1, 0, 0]]);
        (0..quarter_turns % 4).fold(Rot::IDENTITY, |r, _| r.mul(&one))
    }

    /// The site rotation of a child slot.
    pub fn site(slot: usize) -> Rot {
        [Rot::IDENTITY, Rot::ZM90, Rot::Z90][slot]
    }

    /// Matrix product `self · other`.
    pub fn mul(&self, other: &Rot) -> Rot {
        let mut m = [[0i8; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.0[i][k] * other.0[k][j]).sum();
            }
        }
        Rot(m)
    }

    /// `self · v`, exact (each component is ± one component of v).
    pub fn apply(&self, v: V3) -> V3 {
        let mut out = [0.0; 3];
        for (i, o) in out.iter_mut().enumerate() {
            for (k, &x) in v.iter().enumerate() {
                match self.0[i][k] {
                    1 => *o = x,
                    -1 => *o = -x,
                    _ => {}
                }
            }
        }
        out
    }

    /// Half extents of a box rotated by `self` (a permutation of the extents).
    pub fn apply_extents(&self, h: V3) -> V3 {
        self.apply(h).map(f64::abs)
    }

    /// The transpose (= inverse).
    pub fn transpose(&self) -> Rot {
        let m = self.0;
        Rot([
            [m[0][0], m[1][0], m[2][0]],
            [m[0][1], m[1][1], m[2][1]],
            [m[0][2], m[1][2], m[2][2]],
        ])
    }

    /// The rotation as a unit quaternion (w, x, y, z), for the physics engine.
    pub fn quaternion(&self) -> [f64; 4] {
        let m = self.0.map(|r| r.map(f64::from));
        let trace = m[0][0] + m[1][1] + m[2][2];
        // Shepperd's method; entries are 0/±1 so each branch is exact up to the square root.
        if trace > 0.0 {
            let s = (trace + 1.0).sqrt() * 2.0;
            [
                0.25 * s,
                (m[2][1] - m[1][2]) / s,
                (m[0][2] - m[2][0]) / s,
                (m[1][0] - m[0][1]) / s,
            ]
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            [
                (m[2][1] - m[1][2]) / s,
                0.25 * s,
                (m[0][1] + m[1][0]) / s,
                (m[0][2] + m[2][0]) / s,
            ]
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            [
                (m[0][2] - m[2][0]) / s,
                (m[0][1] + m[1][0]) / s,
                0.25 * s,
                (m[1][2] + m[2][1]) / s,
            ]
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            [
                (m[1][0] - m[0][1]) / s,
                (m[0][2] + m[2][0]) / s,
                (m[1][2] + m[2][1]) / s,
                0.25 * s,
            ]
        }
    }
}

/// `a + b`.
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a − b`.
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `s · a`.
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn site_rotations_map_the_long_axis_onto_the_face_normals() {
        for (slot, normal) in NORMALS.iter().enumerate() {
            assert_eq!(Rot::site(slot).apply([0.0, 1.0, 0.0]), *normal);
        }
        // Child +x at angle 0: slot 1 -> parent -y, slot 2 -> parent +y (`docs/reference.md` §6.2 table).
        assert_eq!(Rot::site(1).apply([1.0, 0.0, 0.0]), [0.0, -1.0, 0.0]);
        assert_eq!(Rot::site(2).apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]);
        assert_eq!(Rot::X90.apply([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
        assert_eq!(Rot::y(4), Rot::IDENTITY);
        assert_eq!(Rot::y(1).mul(&Rot::y(3)), Rot::IDENTITY);
        let r = Rot::X90.mul(&Rot::ZM90).mul(&Rot::y(3));
        assert_eq!(r.mul(&r.transpose()), Rot::IDENTITY);
    }

    #[test]
    fn masses_follow_volume() {
        let [plate, cube] = half_masses([&PARENT_PLATE, &CUBE]);
        assert!(
            (cube - 4.081).abs() < 5e-4 && (plate - 0.919).abs() < 5e-4,
            "{cube} {plate}"
        );
        let plates = half_masses([&FACE_PLATES[0], &FACE_PLATES[1], &FACE_PLATES[2]]);
        assert!(plates.iter().all(|m| (m - 5.0 / 3.0).abs() < 1e-12));
    }

    #[test]
    fn quaternions_are_unit_and_match_the_matrix() {
        let rots = [
            Rot::IDENTITY,
            Rot::X90,
            Rot::ZM90,
            Rot::Z90,
            Rot::y(1),
            Rot::y(2),
            Rot::X90.mul(&Rot::Z90).mul(&Rot::y(2)),
        ];
        for r in rots {
            let [w, x, y, z] = r.quaternion();
            assert!((w * w + x * x + y * y + z * z - 1.0).abs() < 1e-15);
            // Rotate e_y by the quaternion and compare with the matrix.
            let v = [0.0, 1.0, 0.0];
            let q = (w, [x, y, z]);
            let cross = |a: V3, b: V3| {
                [
                    a[1] * b[2] - a[2] * b[1],
                    a[2] * b[0] - a[0] * b[2],
                    a[0] * b[1] - a[1] * b[0],
                ]
            };
            let t = scale(cross(q.1, v), 2.0);
            let rotated = add(add(v, scale(t, q.0)), cross(q.1, t));
            let want = r.apply(v);
            for i in 0..3 {
                assert!((rotated[i] - want[i]).abs() < 1e-12, "{r:?}");
            }
        }
    }
}
