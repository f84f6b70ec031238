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
    let mut index = vec![0u32; exclude.len() * count];
    if count == 0 {
        return RankedNeighbours {
            per_point: 0,
            index,
        };
    }
    let want = count + 1;
    let mut found = vec![0u32; exclude.len() * want];
    let mut dist2 = vec![0f32; found.len()];
    tree.nearest_k_into(
        queries,
        NonZeroUsize::new(want).unwrap(),
        &mut found,
        &mut dist2,
    );
    index
        .par_chunks_mut(CHUNK * count)
        .zip(found.par_chunks(CHUNK * want))
        .zip(exclude.par_chunks(CHUNK))
        .for_each(|((out, found), exclude)| {
            for ((row, near), &ex) in out
                .chunks_exact_mut(count)
                .zip(found.chunks_exact(want))
                .zip(exclude)
            {
                // The first occurrence of `ex` dropped, else the farthest
                // (`near` repeats a small frame's farthest point, so what
                // is left is the old rule's padding too).
                let drop = near.iter().position(|&m| m == ex).unwrap_or(count);
                let mut kept = near
                    .iter()
                    .enumerate()
                    .filter(|&(r, _)| r != drop)
                    .map(|(_, &m)| m);
                for slot in row.iter_mut() {
                    *slot = kept.next().unwrap();
                }
            }
        });
    RankedNeighbours {
        per_point: count,
        index,
    }
}

/// [`nearest_excluding`] of the frame's own points, each leaving itself
/// out: the spatial neighbours. Of the points `rows` only when given (row
/// r of the result is point `rows[r]`), else of every point.
pub fn nearest_others(tree: &FrameTree, count: usize, rows: Option<&[u32]>) -> RankedNeighbours {
    match rows {
        None => {
            let exclude: Vec<u32> = (0..tree.len() as u32).collect();
            nearest_excluding(tree, tree.points(), &exclude, count)
        }
        Some(rows) => {
            let points = tree.points();
            let queries: Vec<[f32; 3]> = rows.iter().map(|&i| points[i as usize]).collect();
            nearest_excluding(tree, &queries, rows, count)
        }
    }
}
