use std::num::NonZeroUsize;

use glam::{DMat4, DQuat, DVec3};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::sync::OnceLock;

use crate::leaf_tree::LeafTree;

use crate::align::{CHUNK, transform_points};
use crate::{Result, TemporalError};

/// Points per kd-tree leaf: kiddo's `ImmutableKdTree` default (32).
/// kiddo's immutable construction keeps duplicate and collinear points in
/// one (longer) leaf when they cannot be split, so any input builds. On
/// 64-beam frames 16 and 32 query about equally fast (32 a little faster
/// for frame t-2, and builds faster); 8 and 64+ are slower
/// (measured with a one-off single-thread probe, since removed).
pub const LEAF_BUCKET: usize = 32;

/// kiddo's `ImmutableKdTree<f32, 3>`: Eytzinger stems, arena leaves of
/// [`LEAF_BUCKET`] points, `u32` items (point indices).
type Tree = ImmutableKdTree<f32, 3>;
const _: () = assert!(LEAF_BUCKET == 32, "ImmutableKdTree's bucket size");

/// The rotation applied to a frame's points before they go into its tree,
/// and to the queries. kiddo splits the axes in turn (x, y, z, x, ...);
/// in LiDAR coordinates most points lie on the ground (z nearly constant)
/// or on vertical walls, so a third of the splits cut nothing useful and
/// leaves become thin slabs that every search has to open. Turning the
/// z axis onto (1, 1, 1)/sqrt(3) leaves no such plane axis-aligned. A
/// rotation keeps distances, so the neighbours are the same; the queries
/// are rotated in the same transform that aligns them (no extra cost).
/// Measured on 64 x 2048 frames: about 3.5x fewer ns per query.
pub fn tree_rotation() -> DMat4 {
    DMat4::from_quat(DQuat::from_rotation_arc(DVec3::Z, DVec3::ONE.normalize()))
}

/// The exact nearest neighbour of every query point: `index[i]` into the
/// searched cloud, `dist2[i]` its squared Euclidean distance (float32, as
/// computed by the search).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Neighbours {
    pub index: Vec<u32>,
    pub dist2: Vec<f32>,
}

impl Neighbours {
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Every point its own neighbour at distance 0 (frame 0 searched in
    /// itself).
    pub fn identity(n: usize) -> Neighbours {
        Neighbours {
            index: (0..n as u32).collect(),
            dist2: vec![0.0; n],
        }
    }
}

/// Exact nearest-neighbour search over one frame's points, in that frame's
/// own coordinates turned by [`tree_rotation`] ("tree coordinates"): the
/// nearest point by [`LeafTree`] (built with the frame), the k nearest by
/// kiddo's `ImmutableKdTree` (built on first use: only the baselines and
/// feature variants ask for it).
pub struct FrameTree {
    nearest: LeafTree,
    kiddo: OnceLock<Tree>,
    len: usize,
    rotation: DMat4,
    /// The frame's points in tree coordinates.
    rotated: Vec<[f32; 3]>,
}

impl std::fmt::Debug for FrameTree {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameTree").field("len", &self.len).finish()
    }
}

impl FrameTree {
    /// Builds the tree; `what` names the frame in errors. An empty cloud is
    /// an error (there would be no neighbour to find).
    pub fn build(points: &[[f32; 3]], what: &str) -> Result<FrameTree> {
        if points.is_empty() {
            return Err(TemporalError::EmptyFrame {
                what: what.to_string(),
            });
        }
        if points.len() > u32::MAX as usize {
            return Err(TemporalError::Tree {
                what: what.to_string(),
                msg: format!("{} points: at most {} supported", points.len(), u32::MAX),
            });
        }
        let rotation = tree_rotation();
        let rotated = transform_points(rotation, points);
        Ok(FrameTree {
            nearest: LeafTree::build(&rotated),
            kiddo: OnceLock::new(),
            len: points.len(),
            rotation,
            rotated,
        })
    }

    /// Tree coordinates from the frame's own coordinates.
    pub fn rotation(&self) -> DMat4 {
        self.rotation
    }

    /// The frame's points in tree coordinates.
    pub fn points(&self) -> &[[f32; 3]] {
        &self.rotated
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The nearest point to `q` (tree coordinates): (index, squared
    /// distance).
    pub fn nearest_one(&self, q: &[f32; 3]) -> (u32, f32) {
        let (mut i, mut d) = ([0u32], [0.0f32]);
        self.nearest
            .nearest_run(std::slice::from_ref(q), &mut i, &mut d);
        (i[0], d[0])
    }

    /// Exact nearest neighbours of points given in the frame's own
    /// coordinates (rotates them first).
    pub fn nearest_all(&self, points: &[[f32; 3]]) -> Neighbours {
        self.nearest_all_prepared(&transform_points(self.rotation, points))
    }

    /// Exact nearest neighbours of queries in tree coordinates, in parallel
    /// (rayon, chunks of consecutive queries: LiDAR points in scan order are
    /// spatially coherent, so each query of a chunk starts its search from
    /// the previous one's neighbour).
    pub fn nearest_all_prepared(&self, queries: &[[f32; 3]]) -> Neighbours {
        let mut out = Neighbours {
            index: vec![0; queries.len()],
            dist2: vec![0.0; queries.len()],
        };
        self.nearest_all_into(queries, &mut out.index, &mut out.dist2);
        out
    }

    pub fn nearest_all_into(&self, queries: &[[f32; 3]], index: &mut [u32], dist2: &mut [f32]) {
        assert!(queries.len() == index.len() && queries.len() == dist2.len());
        index
            .par_chunks_mut(CHUNK)
            .zip(dist2.par_chunks_mut(CHUNK))
            .zip(queries.par_chunks(CHUNK))
            .for_each(|((idx, d2), qs)| self.nearest.nearest_run(qs, idx, d2));
    }

    /// The `k` nearest points of every query (tree coordinates), nearest
    /// first, ties to the lower index: `index[i * k..][..k]`, `dist2`
    /// alike; a frame of fewer than `k` points repeats its farthest. In
    /// parallel as [`FrameTree::nearest_all_into`].
    pub fn nearest_k_into(
        &self,
        queries: &[[f32; 3]],
        k: NonZeroUsize,
        index: &mut [u32],
        dist2: &mut [f32],
    ) {
        let k = k.get();
        assert!(index.len() == queries.len() * k && dist2.len() == index.len());
        index
            .par_chunks_mut(CHUNK * k)
            .zip(dist2.par_chunks_mut(CHUNK * k))
            .zip(queries.par_chunks(CHUNK))
            .for_each(|((idx, d2), qs)| self.nearest.nearest_k_run(qs, k, idx, d2));
    }

    /// Up to `k` nearest points to `q` (tree coordinates) within squared
    /// distance `max_dist2` (inclusive), nearest first: (index, squared
    /// distance).
    pub fn nearest_n_within(
        &self,
        q: &[f32; 3],
        k: NonZeroUsize,
        max_dist2: f32,
    ) -> Vec<(u32, f32)> {
        self.kiddo_tree()
            .query(q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .within(max_dist2)
            .execute()
            .into_iter()
            .map(|r| (r.item, r.distance))
            .collect()
    }
}

impl FrameTree {
    fn kiddo_tree(&self) -> &Tree {
        self.kiddo.get_or_init(|| {
            // Cannot fail: kiddo's immutable construction only refuses more
            // points than u32 items hold, which build() already refused.
            Tree::new_from_slice(&self.rotated).expect("at most u32::MAX points")
        })
    }
}

/// Reference nearest neighbours by exhaustive search, in float64, ties to
/// the lowest index. O(n m): for tests and checks only.
pub fn brute_force_nearest(points: &[[f32; 3]], queries: &[[f32; 3]]) -> Neighbours {
    assert!(!points.is_empty());
    let (index, dist2): (Vec<u32>, Vec<f32>) = queries
        .par_iter()
        .map(|q| {
            let mut best = (0u32, f64::INFINITY);
            for (j, p) in points.iter().enumerate() {
                let d: f64 = (0..3).map(|a| (p[a] as f64 - q[a] as f64).powi(2)).sum();
                if d < best.1 {
                    best = (j as u32, d);
                }
            }
            (best.0, best.1 as f32)
        })
        .unzip();
    Neighbours { index, dist2 }
}
