//! Temporal correspondence for P²Net: previous frames aligned into frame t
//! with float64 poses, the exact Euclidean nearest neighbour of every point
//! of frame t in each of its K previous frames, the P²Net input feature
//! (DESIGN.md, "The method", item 4) and the non-learned baselines (among
//! them the RangeNet++ kNN post-processing and its temporal version,
//! `rangenet.rs`).
//!
//! Frames are processed in order by a [`CorrespondenceStream`] (or the thin
//! [`FeatureStream`] on top of it): each frame's kd-tree is built once, in
//! that frame's own Velodyne coordinates, and kept in a ring buffer while the
//! frame is among the K previous ones. Instead of moving a whole previous
//! cloud into frame t (and rebuilding its tree every frame), the points of
//! frame t are moved into each previous frame u (`velo_u_from_velo_t`, f64),
//! queried there, and the neighbour is moved back into frame t (f64) for the
//! feature. A rigid transform keeps distances, so the neighbour is the same.
//!
//! Missing previous frames (the start of a sequence) are replaced by the
//! earliest frame that exists: frame 0 uses itself, its neighbours are its
//! own points at distance 0.
//!
//! ## Feature layouts ([`FeatureLayout`]: `p2net train --prev K --neighbours k --spatial s`)
//!
//! Every neighbour is one block of `q + 5` columns, `dx, dy, dz, r_nn, d,
//! c_nn[0..q]` (offset `x_nb - x_t` in frame t coordinates, the neighbour's
//! remission, its distance, its class scores). A row of the feature is:
//!
//! | columns | what | paper (k = 1, s = 0) |
//! |---|---|---|
//! | `j (q+5) .. (j+1) (q+5)`, j = 0..K | the nearest point of frame t-1-j | yes |
//! | `K (q+5)`, then `q` | `r_t`, `c_t[0..q]`: the point's own remission and scores | yes |
//! | then `K (k-1)` blocks | for u = t-1 .. t-K: its 2nd .. k-th nearest points, nearest first | k > 1 |
//! | then `s` blocks | the s nearest other points of frame t, nearest first | s > 0 |
//!
//! `(K k + s)(q + 5) + q + 1` columns (`K (q + 5) + q + 1` for the paper's:
//! 71 for K = 2, q = 20). The paper's feature is the prefix of every
//! variant's, so the skip rule and the reduced-precision paths, which read
//! the paper's blocks, need nothing else; a run's `config.json` records
//! `k`, and `neighbours` / `spatial` where they differ from the paper
//! (`p2net refine`, `bench`, `calibrate` and the `Refiner` read it from
//! there). Where a frame has fewer points than asked for, the last
//! neighbour found repeats; at frame 0 the "previous" frame is frame 0
//! itself (nearest = the point, then its nearest other points).
//! `p2net features --prev K --neighbours k --spatial s --json` lists the
//! column names (`u1.dx` .. `r_t`, `c0` .., `u1.n2.dx` .., `s1.dx` ..).
//!
//! Speed: the nearest point of every query comes from our own kd-tree
//! (`leaf_tree.rs`: median splits of each cell's widest side, leaf columns
//! scanned with AVX-512, each query starting from the previous one's
//! neighbour), the k nearest from kiddo's `ImmutableKdTree`, built on
//! first use. kiddo splits the axes in turn, which suits LiDAR badly
//! (ground and walls are axis-aligned planes), so both trees live in
//! coordinates turned by [`tree_rotation`] (kiddo's queries about 3.5x
//! faster on 64 x 2048 frames). The tree of frame t is built while its
//! queries run (`rayon::join`). `benches/nn.rs` times our tree against
//! kiddo's on the same points in one run: 15.1 vs 31.5 ms for the 129k
//! queries of a synthetic 64 x 2048 frame (2 threads, loaded machine).
//! `p2net bench` reports CPU time beside wall time because on a shared
//! machine wall time mostly measures the other jobs: align + nn went from
//! ~60 to ~38 ms CPU per simulated 104k-point frame with our tree.

// unsafe: the vectorised kd-tree leaf scan (leaf_tree.rs); every block has its SAFETY comment.
#![allow(unsafe_code)]

mod align;
pub mod baselines;
pub mod bench;
mod error;
mod features;
mod frame;
mod io;
mod layout;
mod leaf_tree;
mod nn;
mod rangenet;
mod ranked;
mod stream;
pub mod synthetic;

pub use align::{transform_points, transform_points_into};
pub use baselines::{KnnVote, KnnVoteMode, knn_vote, knn_vote_points, temporal_vote};
pub use error::TemporalError;
pub use features::{Features, paper_row};
pub use io::{load_frame, uniform_scores, validate_scan, validate_scores};
pub use layout::{
    FeatureLayout, MAX_NEIGHBOURS, MAX_SPATIAL, block_columns, feature_column_names,
    feature_columns,
};
pub use nn::{FrameTree, LEAF_BUCKET, Neighbours, brute_force_nearest, tree_rotation};
pub use rangenet::{
    MAX_KNN, MAX_SEARCH, ProjectedPoints, RangeImage, RangeProjection, RangenetKnn,
    RangenetKnnStream, argmax_labels, rangenet_knn,
};
pub use ranked::{RankedNeighbours, nearest_excluding, nearest_others};
pub use stream::{
    CorrespondenceStream, Correspondences, FeatureStream, Frame, Slot, StageTimes, StreamStep,
    correspond, features_for_frame, step_for_frame,
};

pub type Result<T, E = TemporalError> = std::result::Result<T, E>;

/// Default number of previous frames (the paper's K = 2).
pub const DEFAULT_PREV: usize = 2;
