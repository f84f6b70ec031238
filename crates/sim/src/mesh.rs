//! Triangle soups with a surface per triangle, and the primitives the scene
//! is made of (boxes, prisms, jittered blobs).

use std::sync::OnceLock;

use glam::{Affine3A, Vec3};
use parry3d::bounding_volume::Aabb;
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::shape::Triangle;

use crate::rng::HashRng;

/// What a ray that hits a triangle returns: the label word (raw id in the
/// low 16 bits, instance id in the high 16) and the base remission of the
/// material.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Surface {
    pub label: u32,
    pub remission: f32,
    /// Extra range scatter in metres (foliage lets the beam in a little).
    pub depth_scatter: f32,
    /// Extra probability of no return (glass).
    pub extra_dropout: f32,
}

#[derive(Default)]
pub(crate) struct Mesh {
    pub tris: Vec<Triangle>,
    pub surf: Vec<u32>,
}

impl Mesh {
    pub fn tri(&mut self, a: Vec3, b: Vec3, c: Vec3, s: u32) {
        // Degenerate triangles only slow the BVH down.
        if (b - a).cross(c - a).length_squared() < 1e-12 {
            return;
        }
        self.tris.push(Triangle::new(a, b, c));
        self.surf.push(s);
    }

    pub fn quad(&mut self, a: Vec3, b: Vec3, c: Vec3, d: Vec3, s: u32) {
        self.tri(a, b, c, s);
        self.tri(a, c, d, s);
    }

    /// A hexahedron from its 8 corners: bottom face (0..4) and top face
    /// (4..8), both counter-clockwise seen from above, corner k+4 above k.
    pub fn hexa(&mut self, c: [Vec3; 8], s: u32) {
        self.quad(c[0], c[3], c[2], c[1], s); // bottom
        self.quad(c[4], c[5], c[6], c[7], s); // top
        for k in 0..4 {
            let n = (k + 1) % 4;
            self.quad(c[k], c[n], c[n + 4], c[k + 4], s);
        }
    }

    /// An axis-aligned box `[lo, hi]` in the local frame `xf`.
    pub fn cuboid(&mut self, xf: &Affine3A, lo: Vec3, hi: Vec3, s: u32) {
        let p = |x: f32, y: f32, z: f32| xf.transform_point3(Vec3::new(x, y, z));
        self.hexa(
            [
                p(lo.x, lo.y, lo.z),
                p(hi.x, lo.y, lo.z),
                p(hi.x, hi.y, lo.z),
                p(lo.x, hi.y, lo.z),
                p(lo.x, lo.y, hi.z),
                p(hi.x, lo.y, hi.z),
                p(hi.x, hi.y, hi.z),
                p(lo.x, hi.y, hi.z),
            ],
            s,
        );
    }

    /// A prism around the local z axis from z0 to z1 (radius r, `sides`
    /// facets), with a top cap.
    pub fn prism_z(&mut self, xf: &Affine3A, r: f32, z0: f32, z1: f32, sides: usize, s: u32) {
        let ring = |z: f32, k: usize| {
            let a = std::f32::consts::TAU * k as f32 / sides as f32;
            xf.transform_point3(Vec3::new(r * a.cos(), r * a.sin(), z))
        };
        let top = xf.transform_point3(Vec3::new(0.0, 0.0, z1));
        for k in 0..sides {
            let (a0, a1) = (ring(z0, k), ring(z0, k + 1));
            let (b0, b1) = (ring(z1, k), ring(z1, k + 1));
            self.quad(a0, a1, b1, b0, s);
            self.tri(b0, b1, top, s);
        }
    }

    /// A prism around the local y axis (a wheel), centred at `c`.
    pub fn prism_y(&mut self, xf: &Affine3A, c: Vec3, r: f32, half_w: f32, sides: usize, s: u32) {
        let rot =
            Affine3A::from_translation(c) * Affine3A::from_rotation_x(std::f32::consts::FRAC_PI_2);
        let x = *xf * rot;
        self.prism_z(&x, r, -half_w, half_w, sides, s);
        // bottom cap (the top cap is added by prism_z)
        let bottom = x.transform_point3(Vec3::new(0.0, 0.0, -half_w));
        for k in 0..sides {
            let a = |k: usize| {
                let a = std::f32::consts::TAU * k as f32 / sides as f32;
                x.transform_point3(Vec3::new(r * a.cos(), r * a.sin(), -half_w))
            };
            self.tri(a(k + 1), a(k), bottom, s);
        }
    }

    /// A jittered ellipsoid (icosphere, 80 faces) with radii `radii` in the
    /// local frame `xf`; every vertex is pushed in or out by up to `jitter`
    /// (fraction of the radius).
    pub fn blob(&mut self, xf: &Affine3A, radii: Vec3, jitter: f32, rng: &mut HashRng, s: u32) {
        let (verts, faces) = icosphere();
        let moved: Vec<Vec3> = verts
            .iter()
            .map(|v| {
                let k = 1.0 + jitter * (2.0 * rng.uniform() - 1.0);
                xf.transform_point3(*v * radii * k)
            })
            .collect();
        for f in faces {
            self.tri(moved[f[0]], moved[f[1]], moved[f[2]], s);
        }
    }

    pub fn aabb(&self) -> Aabb {
        let mut lo = Vec3::splat(f32::MAX);
        let mut hi = Vec3::splat(f32::MIN);
        for t in &self.tris {
            for p in [t.a, t.b, t.c] {
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        Aabb::new(lo, hi)
    }

    /// A BVH over the triangles (leaf k = triangle k). Boxes are padded a
    /// little so that flat triangles do not give zero-thickness boxes.
    pub fn bvh(&self) -> Bvh {
        let pad = Vec3::splat(1e-3);
        let leaves: Vec<Aabb> = self
            .tris
            .iter()
            .map(|t| {
                let lo = t.a.min(t.b).min(t.c) - pad;
                let hi = t.a.max(t.b).max(t.c) + pad;
                Aabb::new(lo, hi)
            })
            .collect();
        Bvh::from_leaves(BvhBuildStrategy::Binned, &leaves)
    }
}

type Ico = (Vec<Vec3>, Vec<[usize; 3]>);

/// The unit icosphere subdivided once: 42 vertices, 80 faces.
fn icosphere() -> &'static Ico {
    static ICO: OnceLock<Ico> = OnceLock::new();
    ICO.get_or_init(|| {
        let t = (1.0 + 5f32.sqrt()) / 2.0;
        let mut v: Vec<Vec3> = [
            (-1.0, t, 0.0),
            (1.0, t, 0.0),
            (-1.0, -t, 0.0),
            (1.0, -t, 0.0),
            (0.0, -1.0, t),
            (0.0, 1.0, t),
            (0.0, -1.0, -t),
            (0.0, 1.0, -t),
            (t, 0.0, -1.0),
            (t, 0.0, 1.0),
            (-t, 0.0, -1.0),
            (-t, 0.0, 1.0),
        ]
        .iter()
        .map(|&(x, y, z)| Vec3::new(x, y, z).normalize())
        .collect();
        let f: Vec<[usize; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        let mut mid = std::collections::BTreeMap::new();
        let mut midpoint = |a: usize, b: usize, v: &mut Vec<Vec3>| -> usize {
            let key = (a.min(b), a.max(b));
            *mid.entry(key).or_insert_with(|| {
                v.push(((v[a] + v[b]) * 0.5).normalize());
                v.len() - 1
            })
        };
        let mut faces = Vec::with_capacity(80);
        for [a, b, c] in f {
            let ab = midpoint(a, b, &mut v);
            let bc = midpoint(b, c, &mut v);
            let ca = midpoint(c, a, &mut v);
            faces.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        (v, faces)
    })
}
