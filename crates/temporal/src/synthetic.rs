//! LiDAR-like synthetic frames for benchmarks and tests, without the full
//! simulator: a street (ground plane, two building fronts, parked boxes,
//! poles) scanned by a spinning multi-beam sensor that drives along it.
//! Points come in scan order (beam by beam, azimuth by azimuth), with the
//! duplicates and collinear runs real scans have.

use glam::{DMat4, DVec3};
use p2net_kitti::{Scan, Scores};
use rayon::prelude::*;

/// A small deterministic generator (splitmix64), so that no random-number
/// crate is needed.
#[derive(Debug, Clone)]
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Box { lo: DVec3, hi: DVec3 },
    Pole { x: f64, y: f64, r: f64, top: f64 },
}

/// A static street scene in world coordinates.
#[derive(Debug, Clone)]
pub struct Street {
    shapes: Vec<(Shape, f32)>,
    ground_z: f64,
}

impl Street {
    pub fn new(seed: u64, length: f64) -> Street {
        let mut rng = SplitMix(seed);
        let mut shapes = Vec::new();
        // Building fronts on both sides, with gaps.
        let mut x = -40.0;
        while x < length + 40.0 {
            let w = rng.range(8.0, 25.0);
            for side in [-1.0, 1.0] {
                if rng.f64() < 0.85 {
                    let y0 = side * rng.range(9.0, 13.0);
                    let (ylo, yhi) = if side < 0.0 {
                        (y0 - 10.0, y0)
                    } else {
                        (y0, y0 + 10.0)
                    };
                    let h = rng.range(6.0, 20.0);
                    shapes.push((
                        Shape::Box {
                            lo: DVec3::new(x, ylo, -1.73),
                            hi: DVec3::new(x + w, yhi, h),
                        },
                        0.3,
                    ));
                }
            }
            x += w + rng.range(0.0, 6.0);
        }
        // Parked cars and poles.
        let mut x = -30.0;
        while x < length + 30.0 {
            let side = if rng.f64() < 0.5 { -1.0 } else { 1.0 };
            let y = side * rng.range(4.0, 6.5);
            shapes.push((
                Shape::Box {
                    lo: DVec3::new(x, y - 0.9, -1.73),
                    hi: DVec3::new(x + 4.2, y + 0.9, -0.3),
                },
                0.6,
            ));
            if rng.f64() < 0.5 {
                shapes.push((
                    Shape::Pole {
                        x: x + 2.0,
                        y: -side * 7.5,
                        r: 0.12,
                        top: 4.0,
                    },
                    0.45,
                ));
            }
            x += rng.range(6.0, 14.0);
        }
        Street {
            shapes,
            ground_z: -1.73,
        }
    }

    /// First hit of a ray (origin, unit direction) within `max_range`:
    /// (range, remission).
    fn cast(&self, o: DVec3, d: DVec3, max_range: f64) -> Option<(f64, f32)> {
        let mut best: Option<(f64, f32)> = None;
        let mut take = |t: f64, r: f32| {
            if t > 0.5 && t < max_range && best.is_none_or(|(b, _)| t < b) {
                best = Some((t, r));
            }
        };
        if d.z < -1e-9 {
            take((self.ground_z - o.z) / d.z, 0.2);
        }
        for (shape, rem) in &self.shapes {
            match *shape {
                Shape::Box { lo, hi } => {
                    let inv = d.recip();
                    let t1 = (lo - o) * inv;
                    let t2 = (hi - o) * inv;
                    let tmin = t1.min(t2).max_element();
                    let tmax = t1.max(t2).min_element();
                    if tmax >= tmin.max(0.0) {
                        take(tmin, *rem);
                    }
                }
                Shape::Pole { x, y, r, top } => {
                    let (ox, oy) = (o.x - x, o.y - y);
                    let a = d.x * d.x + d.y * d.y;
                    let b = 2.0 * (ox * d.x + oy * d.y);
                    let c = ox * ox + oy * oy - r * r;
                    let disc = b * b - 4.0 * a * c;
                    if a > 1e-12 && disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / (2.0 * a);
                        let z = o.z + t * d.z;
                        if z <= top && z >= self.ground_z {
                            take(t, *rem);
                        }
                    }
                }
            }
        }
        best
    }
}

/// Pose of the sensor at frame `i`: driving along x at ~1 m per frame,
/// weaving a little, sensor 1.73 m above the ground (world z = 0 at the
/// sensor height of frame 0).
pub fn pose(i: usize) -> DMat4 {
    let t = i as f64;
    let yaw = 0.05 * (0.1 * t).sin();
    DMat4::from_translation(DVec3::new(
        1.0 * t,
        0.8 * (0.05 * t).sin(),
        0.01 * (0.3 * t).sin(),
    )) * DMat4::from_rotation_z(yaw)
}

/// One scan of `beams x azimuths` rays (64 x 2048 is an HDL-64-like
/// frame, ~110-125k returns) from pose `pose(frame)`, in the sensor's own
/// coordinates, scan order. Rays without a return within 80 m are dropped.
pub fn scan(street: &Street, frame: usize, beams: usize, azimuths: usize, seed: u64) -> Scan {
    let world_from_velo = pose(frame);
    let o = world_from_velo.transform_point3(DVec3::ZERO);
    let rows: Vec<Vec<([f32; 3], f32)>> = (0..beams)
        .into_par_iter()
        .map(|b| {
            let mut rng =
                SplitMix(seed ^ ((frame as u64) << 32) ^ (b as u64).wrapping_mul(0x1234_5678_9abc));
            // HDL-64E: +2 deg .. -24.8 deg.
            let elev = (2.0 - 26.8 * b as f64 / (beams.max(2) - 1) as f64).to_radians();
            let mut out = Vec::with_capacity(azimuths);
            for a in 0..azimuths {
                let az = std::f64::consts::TAU * a as f64 / azimuths as f64;
                let dv = DVec3::new(elev.cos() * az.cos(), elev.cos() * az.sin(), elev.sin());
                let dw = world_from_velo.transform_vector3(dv);
                if let Some((r, rem)) = street.cast(o, dw, 80.0) {
                    // Range quantised to 2 mm plus noise, as a real sensor.
                    let r = ((r + rng.range(-0.01, 0.01)) * 500.0).round() / 500.0;
                    let p = dv * r;
                    out.push((
                        [p.x as f32, p.y as f32, p.z as f32],
                        rem + rng.range(-0.05, 0.05) as f32,
                    ));
                }
            }
            out
        })
        .collect();
    let mut s = Scan::default();
    for row in rows {
        for (p, r) in row {
            s.xyz.push(p);
            s.remission.push(r);
        }
    }
    s
}

/// Random class probabilities (rows sum to 1), deterministic in `seed`.
pub fn scores(n: usize, q: usize, seed: u64) -> Scores {
    let mut data = vec![0.0f32; n * q];
    data.par_chunks_mut(q * 1024)
        .enumerate()
        .for_each(|(c, chunk)| {
            let mut rng = SplitMix(seed ^ (c as u64).wrapping_mul(0x9E37_79B9));
            for row in chunk.chunks_exact_mut(q) {
                let mut sum = 0.0;
                for v in row.iter_mut() {
                    *v = rng.f64() as f32 + 1e-3;
                    sum += *v;
                }
                row.iter_mut().for_each(|v| *v /= sum);
            }
        });
    Scores::new(n, q, data)
}
