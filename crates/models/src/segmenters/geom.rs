//! Exact point-cloud geometry for PointNet++ and for spreading scores to
//! every point: farthest point sampling, ball-query grouping, 3-nearest-
//! neighbour inverse-distance interpolation and nearest neighbours. All run
//! in parallel (rayon) and give exactly what the brute-force versions beside
//! them give (same float32 arithmetic, same tie rules); the tests check that.
//!
//! Squared distances are float32 `dx*dx + dy*dy + dz*dz`, as in kiddo's
//! `SquaredEuclidean<f32>`.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// Points per parallel work item.
const CHUNK: usize = 4096;

#[inline]
fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

/// Farthest point sampling: `min(m, n)` indices into `points`, the first
/// `start`, each next one the point farthest (squared distance to the
/// nearest chosen point; ties to the lowest index) from those chosen so far.
/// Coordinates are kept as separate x, y, z arrays so that the distance
/// update and the maximum vectorise; large clouds are split into chunks
/// that run in parallel. The result is identical to
/// [`farthest_point_sampling_naive`] (same float32 arithmetic).
pub fn farthest_point_sampling(points: &[[f32; 3]], m: usize, start: usize) -> Vec<u32> {
    const FPS_CHUNK: usize = 16_384;
    let n = points.len();
    let m = m.min(n);
    if m == 0 {
        return Vec::new();
    }
    assert!(start < n, "FPS start index {start} outside 0..{n}");
    let xs: Vec<f32> = points.iter().map(|p| p[0]).collect();
    let ys: Vec<f32> = points.iter().map(|p| p[1]).collect();
    let zs: Vec<f32> = points.iter().map(|p| p[2]).collect();
    let mut out = Vec::with_capacity(m);
    let mut mind = vec![f32::INFINITY; n];
    let mut cur = start;
    out.push(cur as u32);
    // Updates `md` with the distances to `c` and returns their maximum
    // (lane-wise maxima over blocks of 16, so the loop vectorises without
    // reassociating anything: the values are exactly those of the naive
    // loop).
    fn update(md: &mut [f32], xs: &[f32], ys: &[f32], zs: &[f32], c: [f32; 3]) -> f32 {
        const L: usize = 16;
        let mut lanes = [f32::NEG_INFINITY; L];
        let blocks = md.len() / L;
        for b in 0..blocks {
            let r = b * L..(b + 1) * L;
            let (d, x, y, z) = (&mut md[r.clone()], &xs[r.clone()], &ys[r.clone()], &zs[r]);
            for k in 0..L {
                let dx = x[k] - c[0];
                let dy = y[k] - c[1];
                let dz = z[k] - c[2];
                let nd = dx * dx + dy * dy + dz * dz;
                let v = if nd < d[k] { nd } else { d[k] };
                d[k] = v;
                lanes[k] = if v > lanes[k] { v } else { lanes[k] };
            }
        }
        let mut best = lanes.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        for j in blocks * L..md.len() {
            let dx = xs[j] - c[0];
            let dy = ys[j] - c[1];
            let dz = zs[j] - c[2];
            let nd = dx * dx + dy * dy + dz * dz;
            let v = if nd < md[j] { nd } else { md[j] };
            md[j] = v;
            best = if v > best { v } else { best };
        }
        best
    }
    let parallel = n >= 2 * FPS_CHUNK && rayon::current_num_threads() > 1;
    while out.len() < m {
        let c = points[cur];
        let best = if parallel {
            mind.par_chunks_mut(FPS_CHUNK)
                .zip(xs.par_chunks(FPS_CHUNK))
                .zip(ys.par_chunks(FPS_CHUNK))
                .zip(zs.par_chunks(FPS_CHUNK))
                .map(|(((md, x), y), z)| update(md, x, y, z, c))
                .reduce(|| f32::NEG_INFINITY, f32::max)
        } else {
            update(&mut mind, &xs, &ys, &zs, c)
        };
        // The lowest index holding the maximum.
        cur = mind
            .iter()
            .position(|&d| d == best)
            .expect("the maximum is in the array");
        out.push(cur as u32);
    }
    out
}

/// The textbook O(n m) farthest point sampling, one thread (the reference
/// for [`farthest_point_sampling`]).
pub fn farthest_point_sampling_naive(points: &[[f32; 3]], m: usize, start: usize) -> Vec<u32> {
    let n = points.len();
    let m = m.min(n);
    if m == 0 {
        return Vec::new();
    }
    let mut chosen = vec![start];
    while chosen.len() < m {
        let mut best = (f32::NEG_INFINITY, 0usize);
        for (j, p) in points.iter().enumerate() {
            let d = chosen
                .iter()
                .map(|&c| dist2(p, &points[c]))
                .fold(f32::INFINITY, f32::min);
            if d > best.0 {
                best = (d, j);
            }
        }
        chosen.push(best.1);
    }
    chosen.into_iter().map(|i| i as u32).collect()
}

/// An exact kd-tree over a cloud (kiddo `ImmutableKdTree`), item = index.
pub struct Tree {
    tree: ImmutableKdTree<f32, 3>,
    len: usize,
}

impl Tree {
    /// `points` must not be empty and hold fewer than 2^32 points.
    pub fn new(points: &[[f32; 3]]) -> Tree {
        assert!(!points.is_empty(), "kd-tree over an empty cloud");
        assert!(points.len() < u32::MAX as usize);
        let tree = if points.len() >= 65_536 {
            ImmutableKdTree::new_from_slice_parallel(points)
        } else {
            ImmutableKdTree::new_from_slice(points)
        }
        .expect("kd-tree construction");
        Tree {
            tree,
            len: points.len(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Nearest point: (index, squared distance).
    #[inline]
    pub fn nearest_one(&self, q: &[f32; 3]) -> (u32, f32) {
        let r = self
            .tree
            .query(q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        (r.item, r.distance)
    }

    /// The `k` nearest points (fewer if the cloud is smaller), nearest
    /// first: (index, squared distance).
    pub fn nearest_n(&self, q: &[f32; 3], k: usize) -> Vec<(u32, f32)> {
        let k = NonZeroUsize::new(k.min(self.len).max(1)).unwrap();
        self.tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|r| (r.item, r.distance))
            .collect()
    }

    /// Indices of all points with squared distance `<= r2`, in any order.
    pub fn within(&self, q: &[f32; 3], r2: f32) -> Vec<u32> {
        self.tree
            .query(q)
            .within::<SquaredEuclidean<f32>>(r2)
            .unsorted()
            .execute()
            .into_iter()
            .map(|r| r.item)
            .collect()
    }
}

/// Ball query as in PointNet++: for every centre, the `k` lowest-index
/// points of `points` within `radius` (squared distance `<= radius^2`),
/// in index order; a centre with fewer repeats its first one to fill the
/// `k` slots, and a centre with none (only possible if the centre is not one
/// of `points`) takes its nearest point. Row-major `centers.len() x k`.
pub fn ball_query(points: &[[f32; 3]], centers: &[[f32; 3]], radius: f32, k: usize) -> Vec<u32> {
    let tree = Tree::new(points);
    ball_query_with(&tree, centers, radius, k)
}

/// [`ball_query`] with a tree built over `points` already.
pub fn ball_query_with(tree: &Tree, centers: &[[f32; 3]], radius: f32, k: usize) -> Vec<u32> {
    assert!(k > 0);
    let r2 = radius * radius;
    let mut out = vec![0u32; centers.len() * k];
    out.par_chunks_mut(k)
        .zip(centers.par_iter())
        .for_each(|(row, c)| {
            let mut found = tree.within(c, r2);
            if found.is_empty() {
                found.push(tree.nearest_one(c).0);
            }
            if found.len() > k {
                found.select_nth_unstable(k - 1);
                found.truncate(k);
            }
            found.sort_unstable();
            fill_group(row, &found);
        });
    out
}

fn fill_group(row: &mut [u32], found: &[u32]) {
    for (j, slot) in row.iter_mut().enumerate() {
        *slot = if j < found.len() { found[j] } else { found[0] };
    }
}

/// Brute-force reference for [`ball_query`].
pub fn ball_query_brute(
    points: &[[f32; 3]],
    centers: &[[f32; 3]],
    radius: f32,
    k: usize,
) -> Vec<u32> {
    let r2 = radius * radius;
    let mut out = vec![0u32; centers.len() * k];
    for (row, c) in out.chunks_mut(k).zip(centers) {
        let mut found: Vec<u32> = (0..points.len() as u32)
            .filter(|&j| dist2(&points[j as usize], c) <= r2)
            .take(k)
            .collect();
        if found.is_empty() {
            found.push(nearest_brute(points, c).0);
        }
        fill_group(row, &found);
    }
    out
}

fn nearest_brute(points: &[[f32; 3]], q: &[f32; 3]) -> (u32, f32) {
    let mut best = (0u32, f32::INFINITY);
    for (j, p) in points.iter().enumerate() {
        let d = dist2(p, q);
        if d < best.1 {
            best = (j as u32, d);
        }
    }
    best
}

/// Inverse-distance interpolation weights from the 3 nearest `known`
/// points of every query: `index` and `weight` are row-major `n x 3`;
/// weights are `1 / (d + 1e-8)` normalised to sum to 1, `d` the Euclidean
/// distance. With fewer than 3 known points, the missing slots repeat the
/// nearest one with weight 0.
#[derive(Clone, Debug, PartialEq)]
pub struct Interp {
    pub index: Vec<u32>,
    pub weight: Vec<f32>,
}

fn interp_row(nn: &[(u32, f32)], idx: &mut [u32], w: &mut [f32]) {
    let mut sum = 0.0f32;
    for j in 0..3 {
        if j < nn.len() {
            let inv = 1.0 / (nn[j].1.sqrt() + 1e-8);
            idx[j] = nn[j].0;
            w[j] = inv;
            sum += inv;
        } else {
            idx[j] = nn[0].0;
            w[j] = 0.0;
        }
    }
    for v in w.iter_mut() {
        *v /= sum;
    }
}

/// 3-NN interpolation weights (exact kd-tree search, parallel).
pub fn three_nn_interp(known: &[[f32; 3]], queries: &[[f32; 3]]) -> Interp {
    let tree = Tree::new(known);
    let mut index = vec![0u32; queries.len() * 3];
    let mut weight = vec![0f32; queries.len() * 3];
    index
        .par_chunks_mut(3 * 256)
        .zip(weight.par_chunks_mut(3 * 256))
        .zip(queries.par_chunks(256))
        .for_each(|((ic, wc), qs)| {
            for ((i3, w3), q) in ic.chunks_mut(3).zip(wc.chunks_mut(3)).zip(qs) {
                let nn = tree.nearest_n(q, 3);
                interp_row(&nn, i3, w3);
            }
        });
    Interp { index, weight }
}

/// Brute-force reference for [`three_nn_interp`] (ties to the lower index).
pub fn three_nn_interp_brute(known: &[[f32; 3]], queries: &[[f32; 3]]) -> Interp {
    let mut index = vec![0u32; queries.len() * 3];
    let mut weight = vec![0f32; queries.len() * 3];
    for (i, q) in queries.iter().enumerate() {
        let mut all: Vec<(u32, f32)> = known
            .iter()
            .enumerate()
            .map(|(j, p)| (j as u32, dist2(p, q)))
            .collect();
        all.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        all.truncate(3);
        interp_row(
            &all,
            &mut index[3 * i..3 * i + 3],
            &mut weight[3 * i..3 * i + 3],
        );
    }
    Interp { index, weight }
}

/// The exact nearest point of `points` for every query (parallel).
pub fn nearest_indices(points: &[[f32; 3]], queries: &[[f32; 3]]) -> Vec<u32> {
    let tree = Tree::new(points);
    let mut out = vec![0u32; queries.len()];
    out.par_chunks_mut(CHUNK)
        .zip(queries.par_chunks(CHUNK))
        .for_each(|(o, qs)| {
            for (slot, q) in o.iter_mut().zip(qs) {
                *slot = tree.nearest_one(q).0;
            }
        });
    out
}

/// Brute-force reference for [`nearest_indices`] (ties to the lower index).
pub fn nearest_indices_brute(points: &[[f32; 3]], queries: &[[f32; 3]]) -> Vec<u32> {
    queries.iter().map(|q| nearest_brute(points, q).0).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                [
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-2.0..3.0),
                ]
            })
            .collect()
    }

    #[test]
    fn fps_matches_naive() {
        // Large enough for the parallel path.
        let pts = cloud(10_000, 1);
        let fast = farthest_point_sampling(&pts, 64, 0);
        let slow = farthest_point_sampling_naive(&pts, 64, 0);
        assert_eq!(fast, slow);
        let small = cloud(300, 2);
        assert_eq!(
            farthest_point_sampling(&small, 300, 5),
            farthest_point_sampling_naive(&small, 300, 5)
        );
        // m > n gives every point once.
        let mut all = farthest_point_sampling(&small[..10], 50, 0);
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<u32>>());
    }

    #[test]
    fn fps_parallel_path_matches_naive() {
        let pts = cloud(70_000, 11);
        assert_eq!(
            farthest_point_sampling(&pts, 24, 3),
            farthest_point_sampling_naive(&pts, 24, 3)
        );
    }

    #[test]
    fn fps_with_duplicates_matches_naive() {
        let mut pts = cloud(200, 3);
        let copy = pts.clone();
        pts.extend(copy);
        assert_eq!(
            farthest_point_sampling(&pts, 400, 0),
            farthest_point_sampling_naive(&pts, 400, 0)
        );
    }

    #[test]
    fn ball_query_matches_brute_force() {
        let pts = cloud(5000, 4);
        let centers: Vec<[f32; 3]> = farthest_point_sampling(&pts, 200, 0)
            .iter()
            .map(|&i| pts[i as usize])
            .collect();
        for (radius, k) in [(0.5, 8), (2.0, 16), (6.0, 32)] {
            let fast = ball_query(&pts, &centers, radius, k);
            let slow = ball_query_brute(&pts, &centers, radius, k);
            assert_eq!(fast, slow, "radius {radius} k {k}");
        }
        // Centres not in the cloud, some with nothing in range.
        let far = cloud(50, 5)
            .into_iter()
            .map(|p| [p[0] * 3.0, p[1] * 3.0, p[2]])
            .collect::<Vec<_>>();
        assert_eq!(
            ball_query(&pts, &far, 0.3, 4),
            ball_query_brute(&pts, &far, 0.3, 4)
        );
    }

    #[test]
    fn three_nn_matches_brute_force() {
        let known = cloud(700, 6);
        let queries = cloud(3000, 7);
        let fast = three_nn_interp(&known, &queries);
        let slow = three_nn_interp_brute(&known, &queries);
        assert_eq!(fast.index, slow.index);
        for (a, b) in fast.weight.iter().zip(&slow.weight) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
        for w in fast.weight.chunks(3) {
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
        // Fewer than 3 known points.
        let two = &known[..2];
        let f = three_nn_interp(two, &queries[..20]);
        let s = three_nn_interp_brute(two, &queries[..20]);
        assert_eq!(f, s);
    }

    #[test]
    fn nearest_matches_brute_force() {
        let pts = cloud(2000, 8);
        let queries = cloud(9000, 9);
        assert_eq!(
            nearest_indices(&pts, &queries),
            nearest_indices_brute(&pts, &queries)
        );
    }
}
