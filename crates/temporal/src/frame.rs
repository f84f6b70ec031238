//! The data a frame's search and features work on: a [`Frame`] (checked,
//! with its kd-tree) and frame t's [`Correspondences`] in its previous
//! frames.

use std::sync::Arc;

use glam::DMat4;
use p2net_kitti::{Scan, Scores};

use crate::Result;
use crate::io::{validate_scan, validate_scores};
use crate::layout::FeatureLayout;
use crate::nn::{FrameTree, Neighbours};
use crate::ranked::RankedNeighbours;

/// One frame, ready to be searched: its points (own Velodyne coordinates),
/// remission, class scores, pose and kd-tree.
#[derive(Debug)]
pub struct Frame {
    /// Names the frame in errors ("sequence 04 frame 12", a file path, ...).
    pub label: String,
    pub world_from_velo: DMat4,
    pub velo_from_world: DMat4,
    pub scan: Scan,
    pub scores: Scores,
    pub tree: FrameTree,
}

impl Frame {
    /// Checks the frame (not empty, one score row of finite values per
    /// point) and builds its kd-tree.
    pub fn new(
        label: impl Into<String>,
        world_from_velo: DMat4,
        scan: Scan,
        scores: Scores,
    ) -> Result<Frame> {
        let label = label.into();
        validate_scan(&label, &scan)?;
        validate_scores(&label, scan.len(), None, &scores)?;
        let tree = FrameTree::build(&scan.xyz, &label)?;
        Ok(Frame {
            label,
            world_from_velo,
            velo_from_world: world_from_velo.inverse(),
            scan,
            scores,
            tree,
        })
    }

    pub fn len(&self) -> usize {
        self.scan.len()
    }

    pub fn is_empty(&self) -> bool {
        self.scan.is_empty()
    }
}

/// The neighbours of frame t's points in one previous frame.
#[derive(Debug, Clone)]
pub struct Slot {
    /// The frame searched: t-j, or the earliest frame when t-j is before the
    /// start (the current frame itself at frame 0).
    pub frame: Arc<Frame>,
    /// How many frames back `frame` really is (0: frame t itself).
    pub frames_back: usize,
    /// `velo_t_from_velo_u`: moves points of `frame` into frame t.
    pub t_from_u: DMat4,
    /// For every point of frame t, its nearest point in `frame`.
    pub neighbours: Arc<Neighbours>,
    /// With [`FeatureLayout::neighbours`] = k > 1: the 2nd .. k-th nearest
    /// points in `frame`, nearest first.
    pub more: Option<Arc<RankedNeighbours>>,
}

/// Frame t's correspondences: `slots[j - 1]` is previous frame t-j.
#[derive(Debug, Clone)]
pub struct Correspondences {
    pub slots: Vec<Slot>,
    /// With [`FeatureLayout::spatial`] = s > 0: the s nearest other points
    /// of frame t itself, nearest first.
    pub spatial: Option<Arc<RankedNeighbours>>,
    /// The points of frame t that the variant neighbours (`more`,
    /// `spatial`: row r is point `rows[r]`) and the features are for;
    /// `None`: every point. The previous-frame nearest neighbours are
    /// always of every point (the skip rule reads them).
    pub rows: Option<Arc<[u32]>>,
}

impl Correspondences {
    /// The feature layout these correspondences fill.
    pub fn layout(&self) -> FeatureLayout {
        let per = |r: &Option<Arc<RankedNeighbours>>| r.as_ref().map_or(0, |r| r.per_point);
        FeatureLayout {
            prev: self.slots.len(),
            neighbours: 1 + self.slots.first().map_or(0, |s| per(&s.more)),
            spatial: per(&self.spatial),
        }
    }
}
