//! Temporal correspondence for P²Net: previous frames aligned into frame t
//! with float64 poses, the exact Euclidean nearest neighbour of every point
//! of frame t in each of its K previous frames, the P²Net input feature
//! (DESIGN.md, "The method", item 4) and two non-learned baselines.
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
//! Speed: kiddo splits the axes in turn, which suits LiDAR badly (ground
//! and walls are axis-aligned planes); trees and queries therefore live in
//! coordinates turned by [`tree_rotation`], which made queries about 3.5x
//! faster on 64 x 2048 frames (`benches/nn.rs`; measured with a one-off single-thread probe). The
//! tree of frame t is built while its queries run (`rayon::join`).
//! Measured on `p2net simulate` output (64 x 2048, ~103k points, K = 2) on
//! a 2-vCPU Xeon shared with other builds: ~65 ms CPU for align + nn and
//! ~7 ms for the features per frame, all threads together (`p2net bench`
//! reports CPU time beside wall time because wall time there mostly
//! measures the other jobs).

mod align;
pub mod baselines;
pub mod bench;
mod error;
mod features;
mod io;
mod nn;
mod stream;
pub mod synthetic;

pub use align::{transform_points, transform_points_into};
pub use baselines::{KnnVote, KnnVoteMode, knn_vote, knn_vote_points, temporal_vote};
pub use error::TemporalError;
pub use features::{Features, feature_column_names, feature_columns};
pub use io::{load_frame, uniform_scores, validate_scan, validate_scores};
pub use nn::{FrameTree, LEAF_BUCKET, Neighbours, brute_force_nearest, tree_rotation};
pub use stream::{
    CorrespondenceStream, Correspondences, FeatureStream, Frame, Slot, StageTimes, StreamStep,
    correspond, features_for_frame, step_for_frame,
};

pub type Result<T, E = TemporalError> = std::result::Result<T, E>;

/// Default number of previous frames (the paper's K = 2).
pub const DEFAULT_PREV: usize = 2;
