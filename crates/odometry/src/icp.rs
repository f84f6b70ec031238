//! Point-to-point ICP against the voxel map (KISS-ICP's registration):
//! each source point's closest map point in its voxel's 3 x 3 x 3
//! neighbourhood, correspondences beyond `max_distance` dropped, a
//! Geman-McClure weight, Gauss-Newton steps on SE(3) until the step's norm
//! is below the convergence criterion.

use glam::{DAffine3, DMat3, DVec3};
use rayon::prelude::*;

use crate::se3;
use crate::voxel::{NEIGHBOURHOOD, VoxelMap, voxel_of};

/// Points per task of the data association. Fixed, so that the sums of
/// the linear system are added in the same order whatever the number of
/// threads: the poses are the same bits on every machine and every run.
const CHUNK: usize = 256;

/// Fewer correspondences than this leave the pose as it is (6 unknowns).
const MIN_CORRESPONDENCES: usize = 6;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpSettings {
    pub max_iterations: usize,
    /// Stop when the Gauss-Newton step's norm is below this.
    pub convergence: f64,
}

impl Default for IcpSettings {
    fn default() -> Self {
        IcpSettings {
            max_iterations: 500,
            convergence: 1e-4,
        }
    }
}

/// What ICP found.
#[derive(Debug, Clone)]
pub struct Registration {
    /// `world_from_sensor`.
    pub pose: DAffine3,
    pub iterations: usize,
    pub converged: bool,
    /// Correspondences within the threshold at the last iteration.
    pub inliers: usize,
    /// Their mean distance (m).
    pub mean_residual: f64,
    /// Per source point, the map slot of its correspondence at the last
    /// iteration ([`NO_MATCH`] where none was within the threshold).
    pub matched_slots: Vec<u32>,
}

/// A source point without a correspondence in [`Registration::matched_slots`].
pub const NO_MATCH: u32 = u32::MAX;

/// One source point's candidate list (a Verlet list): the map points of
/// the 3 x 3 x 3 voxels around `anchor` (the point where the list was
/// built) that can still be its closest while it stays within `margin` of
/// the anchor and in the same voxel. ICP's steps after the first move the
/// points by centimetres: most iterations scan a handful of candidates
/// instead of the neighbourhood's up to 540 points, and find the same
/// closest point, bit for bit (the list keeps the map's order, so ties
/// resolve as in a full scan).
#[derive(Clone, Copy)]
struct Candidates {
    anchor: DVec3,
    voxel: [i64; 3],
    start: u32,
    len: u32,
}

impl Candidates {
    const NONE: Candidates = Candidates {
        anchor: DVec3::splat(f64::NAN),
        voxel: [i64::MIN; 3],
        start: 0,
        len: 0,
    };
}

/// A candidate map point and the slot of its voxel.
type Candidate = (DVec3, u32);

/// The candidate lists of one chunk of source points and their storage.
struct ChunkCandidates {
    lists: Vec<Candidates>,
    store: Vec<Candidate>,
}

/// How far (m, as a fraction of the voxel size) a point may move from
/// where its candidate list was built before the list is rebuilt: larger
/// lists, fewer rebuilds.
const MARGIN_FRACTION: f64 = 0.1;

impl ChunkCandidates {
    fn new(n: usize) -> Self {
        ChunkCandidates {
            lists: vec![Candidates::NONE; n],
            store: Vec::new(),
        }
    }

    /// The closest map point to `p` (source point `i` of the chunk) in
    /// its voxel's neighbourhood, its slot and the squared distance.
    fn closest(
        &mut self,
        i: usize,
        map: &VoxelMap,
        p: DVec3,
        margin: f64,
        max_d: f64,
    ) -> Option<(DVec3, u32, f64)> {
        let voxel = voxel_of(p, map.inv_size());
        let list = self.lists[i];
        if list.voxel != voxel || list.anchor.distance_squared(p) > margin * margin {
            self.rebuild(i, map, p, voxel, margin, max_d);
        }
        let list = self.lists[i];
        let mut best = None;
        let mut best_d2 = f64::INFINITY;
        for &(q, slot) in &self.store[list.start as usize..(list.start + list.len) as usize] {
            let d2 = q.distance_squared(p);
            if d2 < best_d2 {
                best_d2 = d2;
                best = Some((q, slot));
            }
        }
        best.map(|(q, slot)| (q, slot, best_d2))
    }

    /// Lists the neighbourhood's points within `min(d0 + 2 margin, max_d +
    /// margin)` of `p`, `d0` its closest: from any point within `margin`
    /// of `p`, a point farther than that is neither the closest nor within
    /// `max_d`.
    fn rebuild(
        &mut self,
        i: usize,
        map: &VoxelMap,
        p: DVec3,
        voxel: [i64; 3],
        margin: f64,
        max_d: f64,
    ) {
        let mut slots = [0u32; 27];
        let mut n = 0;
        for d in NEIGHBOURHOOD {
            if let Some(s) = map.slot([voxel[0] + d[0], voxel[1] + d[1], voxel[2] + d[2]]) {
                slots[n] = s;
                n += 1;
            }
        }
        let slots = &slots[..n];
        let d0_2 = slots
            .iter()
            .flat_map(|&s| map.slot_points(s))
            .map(|q| q.distance_squared(p))
            .fold(f64::INFINITY, f64::min);
        let reach = (d0_2.sqrt() + 2.0 * margin).min(max_d + margin);
        let reach2 = reach * reach;
        // Rebuilt lists go to the end; compact when the dead ones dominate.
        if self.store.len() > 64 * self.lists.len() + 4096 {
            self.compact();
        }
        let start = self.store.len();
        for &s in slots {
            for &q in map.slot_points(s) {
                if q.distance_squared(p) <= reach2 {
                    self.store.push((q, s));
                }
            }
        }
        self.lists[i] = Candidates {
            anchor: p,
            voxel,
            start: start as u32,
            len: (self.store.len() - start) as u32,
        };
    }

    fn compact(&mut self) {
        let mut store = Vec::with_capacity(self.store.len() / 2);
        for list in &mut self.lists {
            let range = list.start as usize..(list.start + list.len) as usize;
            list.start = store.len() as u32;
            store.extend_from_slice(&self.store[range]);
        }
        self.store = store;
    }
}

/// The normal equations `JTJ dx = -JTr` and what went into them.
#[derive(Clone, Copy)]
struct LinearSystem {
    jtj: [[f64; 6]; 6],
    jtr: [f64; 6],
    inliers: usize,
    residual_sum: f64,
}

impl LinearSystem {
    const ZERO: LinearSystem = LinearSystem {
        jtj: [[0.0; 6]; 6],
        jtr: [0.0; 6],
        inliers: 0,
        residual_sum: 0.0,
    };

    /// Adds `w * J^T J` and `w * J^T r` for the residual `r = p - target`
    /// with `J = [I, -hat(p)]` (d(exp(dx) p)/d dx at dx = 0).
    fn add(&mut self, p: DVec3, r: DVec3, w: f64) {
        let rows = [
            [1.0, 0.0, 0.0, 0.0, p.z, -p.y],
            [0.0, 1.0, 0.0, -p.z, 0.0, p.x],
            [0.0, 0.0, 1.0, p.y, -p.x, 0.0],
        ];
        let r = [r.x, r.y, r.z];
        for (row, ra) in rows.iter().zip(r) {
            for i in 0..6 {
                let wi = w * row[i];
                if wi == 0.0 {
                    continue;
                }
                for (a, &rj) in self.jtj[i].iter_mut().zip(row) {
                    *a += wi * rj;
                }
                self.jtr[i] += wi * ra;
            }
        }
    }

    fn merge(mut self, other: &LinearSystem) -> LinearSystem {
        for i in 0..6 {
            for j in 0..6 {
                self.jtj[i][j] += other.jtj[i][j];
            }
            self.jtr[i] += other.jtr[i];
        }
        self.inliers += other.inliers;
        self.residual_sum += other.residual_sum;
        self
    }
}

/// Solves `a x = b` for a symmetric positive definite `a` (Cholesky);
/// `None` where `a` is not positive definite.
pub(crate) fn solve_spd6(a: &[[f64; 6]; 6], b: &[f64; 6]) -> Option<[f64; 6]> {
    let mut l = [[0.0f64; 6]; 6];
    for i in 0..6 {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                let d = a[i][i] - s;
                if d <= 0.0 || !d.is_finite() {
                    return None;
                }
                l[i][i] = d.sqrt();
            } else {
                l[i][j] = (a[i][j] - s) / l[j][j];
            }
        }
    }
    let mut y = [0.0; 6];
    for i in 0..6 {
        y[i] = (b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
    }
    let mut x = [0.0; 6];
    for i in (0..6).rev() {
        x[i] = (y[i] - (i + 1..6).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
    }
    Some(x)
}

/// Aligns `source` (sensor coordinates) to `map`, starting from
/// `initial` (`world_from_sensor`).
pub fn align_points_to_map(
    source: &[DVec3],
    map: &VoxelMap,
    initial: DAffine3,
    max_distance: f64,
    kernel: f64,
    settings: IcpSettings,
) -> Registration {
    let mut pose = initial;
    let mut out = Registration {
        pose,
        iterations: 0,
        converged: false,
        inliers: 0,
        mean_residual: 0.0,
        matched_slots: Vec::new(),
    };
    if map.is_empty() || source.is_empty() {
        out.converged = true;
        return out;
    }
    let max_d2 = max_distance * max_distance;
    let margin = MARGIN_FRACTION * map.voxel_size();
    let k2 = kernel * kernel;
    let mut chunks: Vec<ChunkCandidates> = source
        .chunks(CHUNK)
        .map(|c| ChunkCandidates::new(c.len()))
        .collect();
    let mut matched = vec![NO_MATCH; source.len()];
    for it in 0..settings.max_iterations {
        let parts: Vec<LinearSystem> = source
            .par_chunks(CHUNK)
            .zip(chunks.par_iter_mut())
            .zip(matched.par_chunks_mut(CHUNK))
            .map(|((pts, cands), matched)| {
                let mut sys = LinearSystem::ZERO;
                for (i, (&s, m)) in pts.iter().zip(matched).enumerate() {
                    let p = pose.transform_point3(s);
                    *m = NO_MATCH;
                    if let Some((q, slot, d2)) = cands.closest(i, map, p, margin, max_distance)
                        && d2 < max_d2
                    {
                        let w = k2 / ((kernel + d2) * (kernel + d2));
                        sys.add(p, p - q, w);
                        sys.inliers += 1;
                        sys.residual_sum += d2.sqrt();
                        *m = slot;
                    }
                }
                sys
            })
            .collect();
        let sys = parts.iter().fold(LinearSystem::ZERO, |a, b| a.merge(b));
        out.iterations = it + 1;
        out.inliers = sys.inliers;
        out.mean_residual = if sys.inliers > 0 {
            sys.residual_sum / sys.inliers as f64
        } else {
            0.0
        };
        if sys.inliers < MIN_CORRESPONDENCES {
            break;
        }
        let neg_jtr = sys.jtr.map(|v| -v);
        let Some(dx) = solve_spd6(&sys.jtj, &neg_jtr) else {
            break;
        };
        let step = se3::exp(
            DVec3::new(dx[0], dx[1], dx[2]),
            DVec3::new(dx[3], dx[4], dx[5]),
        );
        pose = step * pose;
        out.pose = pose;
        if dx.iter().map(|v| v * v).sum::<f64>().sqrt() < settings.convergence {
            out.converged = true;
            break;
        }
    }
    out.matched_slots = matched;
    out
}

/// How well the scan constrains translation, from the map's local surface
/// normals at ICP's correspondences (`matched_slots` of a
/// [`Registration`]): the smallest eigenvalue of `sum n n^T` over the
/// planar voxels matched, divided by their number (1/3 for normals spread
/// evenly over all directions, 0 where one direction has no surface facing
/// it: a flat plane, a tunnel). Point-to-point ICP's own `J^T J` cannot
/// tell: its translation block is the identity times the weight whatever
/// the geometry.
pub fn translation_observability(map: &VoxelMap, matched_slots: &[u32]) -> f64 {
    let parts: Vec<(DMat3, usize)> = matched_slots
        .par_chunks(CHUNK)
        .map(|slots| {
            let mut a = DMat3::ZERO;
            let mut n = 0usize;
            for &slot in slots.iter().filter(|&&s| s != NO_MATCH) {
                if let Some(normal) = planar_normal(map.slot_points(slot)) {
                    a += outer(normal, normal);
                    n += 1;
                }
            }
            (a, n)
        })
        .collect();
    let (a, n) = parts
        .iter()
        .fold((DMat3::ZERO, 0), |(a, n), (b, m)| (a + *b, n + m));
    if n == 0 {
        return 0.0;
    }
    sym3_eigen(&a).0[0] / n as f64
}

fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// The normal of `points` where they are planar (at least 5 points, the
/// smallest spread at most a tenth of the middle one), else `None`.
fn planar_normal(points: &[DVec3]) -> Option<DVec3> {
    if points.len() < 5 {
        return None;
    }
    let mean = points.iter().copied().sum::<DVec3>() / points.len() as f64;
    let cov = points
        .iter()
        .fold(DMat3::ZERO, |c, &p| c + outer(p - mean, p - mean));
    let (values, smallest) = sym3_eigen(&cov);
    (values[0] <= 0.1 * values[1] && values[1] > 0.0).then_some(smallest)
}

/// Eigenvalues of a symmetric 3 x 3 matrix in ascending order and the
/// unit eigenvector of the smallest (closed form: Smith 1961).
pub(crate) fn sym3_eigen(m: &DMat3) -> ([f64; 3], DVec3) {
    let a = m.to_cols_array_2d();
    let p1 = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    let q = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
    let values = if p1 == 0.0 {
        let mut d = [a[0][0], a[1][1], a[2][2]];
        d.sort_by(f64::total_cmp);
        d
    } else {
        let p2 = (a[0][0] - q).powi(2) + (a[1][1] - q).powi(2) + (a[2][2] - q).powi(2) + 2.0 * p1;
        let p = (p2 / 6.0).sqrt();
        let b = (*m - DMat3::IDENTITY * q) * (1.0 / p);
        let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
        let phi = r.acos() / 3.0;
        let largest = q + 2.0 * p * phi.cos();
        let smallest = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
        [smallest, 3.0 * q - largest - smallest, largest]
    };
    // The eigenvector of the smallest: the rows of (M - l I) span the
    // plane orthogonal to it; the largest cross product of two rows is
    // the best conditioned.
    let s = *m - DMat3::IDENTITY * values[0];
    let rows = [s.row(0), s.row(1), s.row(2)];
    let candidates = [
        rows[0].cross(rows[1]),
        rows[0].cross(rows[2]),
        rows[1].cross(rows[2]),
    ];
    let best = candidates
        .into_iter()
        .max_by(|x, y| x.length_squared().total_cmp(&y.length_squared()))
        .expect("three candidates");
    let v = if best.length_squared() > 0.0 {
        best.normalize()
    } else {
        // Two or three equal smallest eigenvalues: any vector of their
        // space; the axis of the smallest diagonal entry is one.
        DVec3::Z
    };
    (values, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_hand_system() {
        let mut a = [[0.0; 6]; 6];
        for i in 0..6 {
            a[i][i] = 2.0 + i as f64;
            if i > 0 {
                a[i][i - 1] = 0.5;
                a[i - 1][i] = 0.5;
            }
        }
        let x_true = [1.0, -2.0, 0.5, 3.0, 0.0, -1.0];
        let mut b = [0.0; 6];
        for i in 0..6 {
            b[i] = (0..6).map(|j| a[i][j] * x_true[j]).sum();
        }
        let x = solve_spd6(&a, &b).unwrap();
        for i in 0..6 {
            assert!((x[i] - x_true[i]).abs() < 1e-12);
        }
        a[2][2] = -1.0;
        assert!(solve_spd6(&a, &b).is_none());
    }

    #[test]
    fn eigen_of_hand_matrices() {
        let m = DMat3::from_diagonal(DVec3::new(3.0, 1.0, 2.0));
        let (v, e) = sym3_eigen(&m);
        assert_eq!(v, [1.0, 2.0, 3.0]);
        assert!((e.abs() - DVec3::Y).length() < 1e-12);
        // [[2,1,0],[1,2,0],[0,0,5]]: eigenvalues 1, 3, 5; smallest along (1,-1,0)/sqrt2.
        let m = DMat3::from_cols(
            DVec3::new(2.0, 1.0, 0.0),
            DVec3::new(1.0, 2.0, 0.0),
            DVec3::new(0.0, 0.0, 5.0),
        );
        let (v, e) = sym3_eigen(&m);
        for (a, b) in v.iter().zip([1.0, 3.0, 5.0]) {
            assert!((a - b).abs() < 1e-12, "{v:?}");
        }
        assert!((e.x + e.y).abs() < 1e-12 && e.z.abs() < 1e-12);
    }
}
