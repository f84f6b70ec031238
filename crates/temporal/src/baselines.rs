//! Non-learned refiners on the same correspondences, to show what the
//! learned network adds.

use std::num::NonZeroUsize;
use std::sync::Arc;

use p2net_kitti::{Scores, argmax};
use rayon::prelude::*;

use crate::Result;
use crate::frame::{Correspondences, Frame};
use crate::nn::FrameTree;

const ROWS: usize = 1024;

/// Temporal vote: each point's scores averaged (equal weights) with the
/// scores of its nearest neighbours in the previous frames, leaving out
/// neighbours farther than `max_dist` metres. A previous frame that fills
/// several slots (the start of a sequence) counts once; the frame itself
/// (frame 0) adds nothing.
pub fn temporal_vote(current: &Frame, corr: &Correspondences, max_dist: f32) -> Scores {
    let q = current.scores.q;
    let n = current.len();
    let max2 = max_dist * max_dist;
    let mut slots = Vec::new();
    for (j, s) in corr.slots.iter().enumerate() {
        let repeated = corr.slots[..j]
            .iter()
            .any(|o| Arc::ptr_eq(&o.frame, &s.frame));
        if !repeated && s.frames_back > 0 {
            slots.push(s);
        }
    }
    let mut data = vec![0.0f32; n * q];
    data.par_chunks_mut(ROWS * q)
        .enumerate()
        .for_each(|(chunk, rows)| {
            let start = chunk * ROWS;
            let mut acc = vec![0.0f32; q];
            for (r, out) in rows.chunks_exact_mut(q).enumerate() {
                let i = start + r;
                acc.copy_from_slice(current.scores.row(i));
                let mut count = 1.0f32;
                for s in &slots {
                    if s.neighbours.dist2[i] <= max2 {
                        let m = s.neighbours.index[i] as usize;
                        for (a, v) in acc.iter_mut().zip(s.frame.scores.row(m)) {
                            *a += v;
                        }
                        count += 1.0;
                    }
                }
                for (o, a) in out.iter_mut().zip(&acc) {
                    *o = a / count;
                }
            }
        });
    Scores::new(n, q, data)
}

/// How the single-frame kNN vote combines the neighbours.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KnnVoteMode {
    /// Mean of the neighbours' scores.
    Mean,
    /// Fraction of the neighbours whose top class is c (RangeNet++ votes
    /// labels); the point's own scores break ties (weight 1e-3).
    Label,
}

/// Single-frame kNN vote in 3D, in the spirit of RangeNet++'s
/// post-processing (there: k = 5 neighbours in a range-image window within
/// a 1 m cut-off): each point takes the vote of its `k` nearest points
/// (itself included) within `cutoff` metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnnVote {
    pub k: usize,
    pub cutoff: f32,
    pub mode: KnnVoteMode,
}

impl Default for KnnVote {
    fn default() -> Self {
        KnnVote {
            k: 5,
            cutoff: 1.0,
            mode: KnnVoteMode::Label,
        }
    }
}

/// [`KnnVote`] on a frame (its kd-tree is reused).
pub fn knn_vote(frame: &Frame, params: &KnnVote) -> Scores {
    knn_vote_tree(&frame.tree, &frame.scores, params)
}

/// [`KnnVote`] on bare points and their scores (builds a tree).
pub fn knn_vote_points(xyz: &[[f32; 3]], scores: &Scores, params: &KnnVote) -> Result<Scores> {
    let tree = FrameTree::build(xyz, "knn vote input")?;
    Ok(knn_vote_tree(&tree, scores, params))
}

fn knn_vote_tree(tree: &FrameTree, scores: &Scores, params: &KnnVote) -> Scores {
    let xyz = tree.points();
    assert_eq!(xyz.len(), scores.n);
    let q = scores.q;
    let k = NonZeroUsize::new(params.k.max(1)).unwrap();
    let max2 = params.cutoff * params.cutoff;
    let mut data = vec![0.0f32; scores.n * q];
    data.par_chunks_mut(ROWS * q)
        .enumerate()
        .for_each(|(chunk, rows)| {
            let start = chunk * ROWS;
            for (r, out) in rows.chunks_exact_mut(q).enumerate() {
                let i = start + r;
                let nbrs = tree.nearest_n_within(&xyz[i], k, max2);
                // The point itself is always within the cut-off; a duplicate
                // may stand in for it, which gives the same vote.
                let count = nbrs.len().max(1) as f32;
                out.fill(0.0);
                match params.mode {
                    KnnVoteMode::Mean => {
                        for (m, _) in &nbrs {
                            for (o, v) in out.iter_mut().zip(scores.row(*m as usize)) {
                                *o += v;
                            }
                        }
                        if nbrs.is_empty() {
                            out.copy_from_slice(scores.row(i));
                        } else {
                            out.iter_mut().for_each(|o| *o /= count);
                        }
                    }
                    KnnVoteMode::Label => {
                        if nbrs.is_empty() {
                            out[argmax(scores.row(i))] += 1.0;
                        }
                        for (m, _) in &nbrs {
                            out[argmax(scores.row(*m as usize))] += 1.0;
                        }
                        let own = scores.row(i);
                        for (o, s) in out.iter_mut().zip(own) {
                            *o = *o / count * (1.0 - 1e-3) + s * 1e-3;
                        }
                    }
                }
            }
        });
    Scores::new(scores.n, q, data)
}
