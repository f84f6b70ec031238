//! The spinning multi-beam LiDAR: ray directions, ray casting against the
//! static BVH and the posed moving things, and the return model (range
//! noise, dropouts, remission).

use glam::{Affine3A, DMat4, Mat3, Vec3};
use parry3d::bounding_volume::Aabb;
use parry3d::partitioning::{Bvh, BvhBuildStrategy, BvhLeafCost};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::Triangle;
use rayon::prelude::*;

use crate::mesh::Surface;
use crate::rng::{HashRng, mix};
use crate::scene::{Mover, Scene};
use crate::{BeamLayout, SimConfig};

/// Beam elevations in degrees, top to bottom. `TwoBlock` with 8 beams or
/// more is the HDL-64E's layout: the upper half densely spaced over the top
/// 38.5 % of the field of view, the lower half over the rest.
pub(crate) fn beam_elevations(beams: usize, up: f32, down: f32, layout: BeamLayout) -> Vec<f32> {
    if beams == 1 {
        return vec![up];
    }
    if beams < 8 || layout == BeamLayout::Uniform {
        return (0..beams)
            .map(|i| up + (down - up) * i as f32 / (beams - 1) as f32)
            .collect();
    }
    let n_up = beams / 2;
    let n_low = beams - n_up;
    let split = up + 0.385 * (down - up);
    let mut out: Vec<f32> = (0..n_up)
        .map(|i| up + (split - up) * i as f32 / (n_up - 1) as f32)
        .collect();
    let step = (split - down) / n_low as f32;
    out.extend((0..n_low).map(|i| split - step * (i + 1) as f32));
    out
}

/// Unit ray directions in the Velodyne frame, beam after beam, each beam
/// sweeping the full circle. Every beam has a small fixed calibration
/// offset in elevation and azimuth.
pub(crate) fn ray_directions(cfg: &SimConfig, seed: u64) -> Vec<Vec3> {
    let elev = beam_elevations(cfg.beams, cfg.fov_up_deg, cfg.fov_down_deg, cfg.beam_layout);
    let mut dirs = Vec::with_capacity(cfg.beams * cfg.azimuth_steps);
    for (b, el) in elev.iter().enumerate() {
        let mut r = HashRng::new(seed, 0xBEA4, b as u64);
        let el = (el + 0.02 * r.normal()).to_radians();
        let az0 = 0.05f32.to_radians() * r.normal();
        let (se, ce) = el.sin_cos();
        for j in 0..cfg.azimuth_steps {
            let az = az0 + std::f32::consts::TAU * j as f32 / cfg.azimuth_steps as f32;
            let (sa, ca) = az.sin_cos();
            dirs.push(Vec3::new(ce * ca, ce * sa, se));
        }
    }
    dirs
}

/// One simulated return.
#[derive(Clone, Copy)]
pub(crate) struct Return {
    pub xyz: [f32; 3],
    pub remission: f32,
    pub label: u32,
}

#[derive(Clone, Copy)]
struct MoverHit {
    t: f32,
    tri: u32,
}

impl BvhLeafCost for MoverHit {
    fn cost(&self) -> f32 {
        self.t
    }
}

struct Active<'a> {
    mover: &'a Mover,
    local_from_world: Affine3A,
    world_from_local: Affine3A,
}

/// The box the ego vehicle occupies in the Velodyne frame: returns from it
/// are removed (and it hides what is behind it). The sensor sits on a roof
/// rack well above the car, so only the body below the bonnet and boot line
/// (0.7 m above the road) masks rays: the real scans lose the lowest two or
/// three beams to the front and back only, and keep them to the sides.
pub(crate) fn ego_boxes() -> [Aabb; 1] {
    let h = crate::scene::SENSOR_HEIGHT;
    [Aabb::new(
        Vec3::new(-2.7, -0.9, -h + 0.25),
        Vec3::new(2.4, 0.9, -h + 0.72),
    )]
}

fn normal(t: &Triangle) -> Vec3 {
    (t.b - t.a).cross(t.c - t.a).normalize_or_zero()
}

pub(crate) struct Caster<'a> {
    pub cfg: &'a SimConfig,
    pub seed: u64,
    pub scene: &'a Scene,
    pub bvh: &'a Bvh,
    pub dirs: &'a [Vec3],
    /// Per ray: the range at which it hits the ego vehicle (`f32::MAX`: never).
    pub ego_t: &'a [f32],
}

/// Where each ray hits the ego vehicle (fixed in the Velodyne frame).
pub(crate) fn ego_ranges(dirs: &[Vec3]) -> Vec<f32> {
    let ego = ego_boxes();
    dirs.iter()
        .map(|d| {
            let ray = Ray::new(Vec3::ZERO, *d);
            ego.iter()
                .filter_map(|b| b.cast_local_ray(&ray, f32::MAX, true))
                .fold(f32::MAX, f32::min)
        })
        .collect()
}

impl Caster<'_> {
    /// All returns of one frame, in ray order.
    pub fn scan(&self, frame: usize) -> Vec<Return> {
        let pose: DMat4 = self.scene.world_from_velo[frame];
        let rot = Mat3::from_cols(
            pose.x_axis.truncate().as_vec3(),
            pose.y_axis.truncate().as_vec3(),
            pose.z_axis.truncate().as_vec3(),
        );
        let origin = pose.w_axis.truncate().as_vec3();
        let max_range = self.cfg.max_range;

        // The moving things near the sensor at this frame, in a small BVH.
        let mut active = Vec::new();
        let mut boxes = Vec::new();
        for m in &self.scene.movers {
            let Some(world_from_local) = m.pose(&self.scene.road, frame) else {
                continue;
            };
            let c = world_from_local.transform_point3(m.center);
            if (c - origin).length() > max_range + m.radius {
                continue;
            }
            boxes.push(Aabb::new(
                c - Vec3::splat(m.radius),
                c + Vec3::splat(m.radius),
            ));
            active.push(Active {
                mover: m,
                local_from_world: world_from_local.inverse(),
                world_from_local,
            });
        }
        let movers_bvh =
            (!boxes.is_empty()).then(|| Bvh::from_leaves(BvhBuildStrategy::Binned, &boxes));
        let frame_key = mix(self.seed ^ (frame as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));

        let cast = |i: usize| -> Option<Return> {
            let dl = self.dirs[i];
            let dw = rot * dl;
            let ray = Ray::new(origin, dw);
            // Rays are searched only up to the ego vehicle: a ray that hits
            // it finds nothing and gives no return (ego points removed).
            let mut best = self.ego_t[i].min(max_range);
            let tris = &self.scene.mesh.tris;
            let mut hit: Option<(Vec3, u32)> = None;
            if let Some((k, t)) = self.bvh.cast_ray(&ray, best, |leaf, b| {
                tris[leaf as usize].cast_local_ray(&ray, b, true)
            }) {
                best = t;
                hit = Some((normal(&tris[k as usize]), self.scene.mesh.surf[k as usize]));
            }
            if let Some(movers_bvh) = &movers_bvh
                && let Some((k, h)) = movers_bvh.find_best(
                    best,
                    |node, so_far| node.cast_ray(&ray, so_far),
                    |k, so_far| {
                        let a = &active[k as usize];
                        let lr = Ray::new(
                            a.local_from_world.transform_point3(origin),
                            a.local_from_world.transform_vector3(dw),
                        );
                        let mesh = &a.mover.mesh;
                        a.mover
                            .bvh
                            .cast_ray(&lr, so_far, |leaf, b| {
                                mesh.tris[leaf as usize].cast_local_ray(&lr, b, true)
                            })
                            .map(|(tri, t)| MoverHit { t, tri })
                    },
                )
            {
                best = h.t;
                let a = &active[k as usize];
                let n_local = normal(&a.mover.mesh.tris[h.tri as usize]);
                let n = a.world_from_local.transform_vector3(n_local);
                hit = Some((n, a.mover.mesh.surf[h.tri as usize]));
            }
            let (n, surf) = hit?;
            let surface: &Surface = &self.scene.surfaces[surf as usize];
            self.respond(frame_key, i as u64, dl, best, n.dot(dw).abs(), surface)
        };

        (0..self.dirs.len())
            .into_par_iter()
            .with_min_len(2048)
            .filter_map(cast)
            .collect()
    }

    /// The return of a ray that hit `surface` at range `t`, or `None` when it
    /// drops out.
    fn respond(
        &self,
        frame_key: u64,
        ray: u64,
        dir: Vec3,
        t: f32,
        cos: f32,
        surface: &Surface,
    ) -> Option<Return> {
        if t < 0.9 {
            return None;
        }
        let mut rng = HashRng::new(frame_key, ray, 0x5A5A);
        let rel = t / self.cfg.max_range;
        let remission = remission(surface.remission, cos, t, &mut rng);
        let grazing = (1.0 - cos).powi(8);
        let p_drop = self.cfg.dropout
            + surface.extra_dropout
            + 0.05 * grazing
            + 0.3 * rel * rel * rel
            + near_loss(t);
        if rng.uniform() < p_drop {
            return None;
        }
        let r = (t
            + self.cfg.range_noise_m * rng.normal_fast()
            + surface.depth_scatter * rng.uniform())
        .max(0.5);
        let p = dir * r;
        Some(Return {
            xyz: [p.x, p.y, p.z],
            remission,
            label: surface.label,
        })
    }
}

/// The extra loss of returns nearer than 5.5 m. The real frames hold about
/// half the returns within 5 m that their beam pattern predicts (the
/// lowest lasers see the ground there, and read weaker).
fn near_loss(t: f32) -> f32 {
    0.5 * ((5.5 - t) / 1.0).clamp(0.0, 1.0)
}

/// Returns weaker than this read as remission 0, as in the real scans
/// (a tenth of their points: dark car paint, glass, far things).
const REMISSION_FLOOR: f32 = 0.07;
/// Remission halves at about this range (metres): beyond 60 m nearly every
/// real return reads 0, between 40 and 60 m half of them.
const REMISSION_FALLOFF_M: f32 = 36.0;
/// Share of returns without a remission reading at any range (the real
/// frames' near returns read 0 about one time in twenty).
const REMISSION_MISSING: f32 = 0.05;

/// The remission of one return from a material of base remission `base`
/// at incidence cosine `cos` and range `t` metres. KITTI's remission hardly
/// depends on the incidence angle (the ground at grazing incidence reads
/// like a wall), falls steeply beyond 30 m, and scatters by about a quarter
/// from point to point on one surface.
fn remission(base: f32, cos: f32, t: f32, rng: &mut HashRng) -> f32 {
    let falloff = 1.0 / (1.0 + (t / REMISSION_FALLOFF_M).powi(4));
    let v = base * (1.0 + 0.22 * rng.normal_fast()) * (0.85 + 0.15 * cos) * falloff
        + 0.02 * rng.normal_fast();
    if v < REMISSION_FLOOR || rng.uniform() < REMISSION_MISSING {
        0.0
    } else {
        v.min(1.0)
    }
}
