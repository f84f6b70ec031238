//! The further neighbours of the feature variants ([`crate::FeatureLayout`]):
//! for every query, the `count` nearest points of a frame other than one
//! point already taken (the nearest neighbour of the paper's feature, or
//! the query point itself), nearest first.

use std::num::NonZeroUsize;

use rayon::prelude::*;

use crate::align::CHUNK;
use crate::nn::FrameTree;

/// `count` neighbours per query, row after row.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RankedNeighbours {
    pub per_point: usize,
    /// `index[i * per_point + r]`: the (r+2)-th nearest point of query i
    /// (rank 1 being the one excluded), into the searched frame.
    pub index: Vec<u32>,
}

impl RankedNeighbours {
    /// The neighbours of query `i`, nearest first.
    pub fn of(&self, i: usize) -> &[u32] {
        &self.index[i * self.per_point..(i + 1) * self.per_point]
    }
}

/// For every query (tree coordinates), its `count` nearest points in
/// `tree` leaving out `exclude[i]`: the `count + 1` nearest are searched,
/// `exclude[i]` is dropped from them (or, when it is not among them, e.g.
/// a duplicate point stood in for it, the farthest). A frame with fewer
/// points repeats the last one kept (or `exclude[i]` when none is left).
pub fn nearest_excluding(
    tree: &FrameTree,
    queries: &[[f32; 3]],
    exclude: &[u32],
    count: usize,
) -> RankedNeighbours {
    assert_eq!(queries.len(), exclude.len());
    let mut index = vec![0u32; queries.len() * count];
    if count == 0 {
        return RankedNeighbours {
            per_point: 0,
            index,
        };
    }
    let want = NonZeroUsize::new(count + 1).unwrap();
    index
        .par_chunks_mut(CHUNK * count)
        .enumerate()
        .for_each(|(chunk, out)| {
            let start = chunk * CHUNK;
            for (r, row) in out.chunks_exact_mut(count).enumerate() {
                let i = start + r;
                let found = tree.nearest_n_within(&queries[i], want, f32::INFINITY);
                let mut kept: Vec<u32> = Vec::with_capacity(count + 1);
                let mut dropped = false;
                for (m, _) in &found {
                    if !dropped && *m == exclude[i] {
                        dropped = true;
                    } else {
                        kept.push(*m);
                    }
                }
                kept.truncate(count);
                let pad = kept.last().copied().unwrap_or(exclude[i]);
                for (slot, value) in row
                    .iter_mut()
                    .zip(kept.iter().chain(std::iter::repeat(&pad)))
                {
                    *slot = *value;
                }
            }
        });
    RankedNeighbours {
        per_point: count,
        index,
    }
}
