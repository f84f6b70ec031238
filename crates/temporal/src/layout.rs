//! [`FeatureLayout`]: which blocks a P²Net feature row holds, in which
//! order, and their columns (no data: [`crate::Features`] is one frame's).

use crate::{Result, TemporalError};

/// Columns of one neighbour block: `dx, dy, dz, r_nn, d, c_nn[0..q]`.
pub const fn block_columns(q: usize) -> usize {
    q + 5
}

/// Columns of the P²Net feature with `k` previous frames and `q` classes:
/// `k * (q + 5) + q + 1` (3q + 11 for k = 2).
pub const fn feature_columns(q: usize, k: usize) -> usize {
    FeatureLayout::paper(k).columns(q)
}

/// Names of the feature columns, in order: `u1.dx, u1.dy, u1.dz, u1.r_nn,
/// u1.d, u1.c0 .. u1.c{q-1}, u2...., r_t, c0 .. c{q-1}` (`uj` = frame t-j).
pub fn feature_column_names(q: usize, k: usize) -> Vec<String> {
    FeatureLayout::paper(k).column_names(q)
}

/// The most neighbours per previous frame (`--neighbours`) and spatial
/// neighbours (`--spatial`) a layout may have.
pub const MAX_NEIGHBOURS: usize = 16;
pub const MAX_SPATIAL: usize = 32;

/// Which neighbours the feature of a point holds: its `neighbours` nearest
/// points in each of `prev` previous frames, and its `spatial` nearest other
/// points of the current frame. `neighbours = 1, spatial = 0` is the paper.
///
/// Every neighbour is one block `dx, dy, dz, r_nn, d, c_nn[0..q]`
/// ([`block_columns`]: offset in frame t coordinates, its remission, its
/// distance, its scores). A row is, in this order:
///
/// 1. the paper's feature: for u = t-1 .. t-K the nearest neighbour's block,
///    then `r_t, c_t[0..q]` (the point's own remission and scores);
/// 2. with `neighbours = k > 1`: for u = t-1 .. t-K, the blocks of the
///    2nd .. k-th nearest points of frame u, nearest first;
/// 3. with `spatial = s > 0`: the blocks of the s nearest other points of
///    frame t, nearest first (`dx = x_nb - x_t`).
///
/// The extra blocks come after the paper's columns so that the paper's
/// feature is a prefix of every variant's: the skip rule and the fast
/// paths, which read the paper's blocks, work unchanged on any variant.
/// Where a frame has too few points, the missing neighbours repeat the last
/// one found (the nearest, or the point itself, in a frame of one point);
/// at frame 0 the previous frames are frame 0 itself, so its nearest
/// "previous" neighbour is the point itself and the next ones are its
/// nearest other points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct FeatureLayout {
    pub prev: usize,
    pub neighbours: usize,
    pub spatial: usize,
}

impl FeatureLayout {
    /// The paper's feature with `prev` previous frames.
    pub const fn paper(prev: usize) -> FeatureLayout {
        FeatureLayout {
            prev,
            neighbours: 1,
            spatial: 0,
        }
    }

    /// Refuses a layout that cannot be built, naming the setting.
    pub fn validate(&self) -> Result<()> {
        if self.prev == 0 {
            return Err(TemporalError::BadPrev(self.prev));
        }
        if !(1..=MAX_NEIGHBOURS).contains(&self.neighbours) {
            return Err(TemporalError::Layout(format!(
                "{} neighbours per previous frame: must be 1..={MAX_NEIGHBOURS}",
                self.neighbours
            )));
        }
        if self.spatial > MAX_SPATIAL {
            return Err(TemporalError::Layout(format!(
                "{} spatial neighbours: must be 0..={MAX_SPATIAL}",
                self.spatial
            )));
        }
        Ok(())
    }

    /// Whether this is the paper's feature (any K).
    pub fn is_paper(&self) -> bool {
        self.neighbours == 1 && self.spatial == 0
    }

    /// Neighbour blocks per row.
    pub const fn blocks(&self) -> usize {
        self.prev * self.neighbours + self.spatial
    }

    /// `(K k + s) (q + 5) + q + 1` columns.
    pub const fn columns(&self, q: usize) -> usize {
        self.blocks() * block_columns(q) + q + 1
    }

    /// Offset of `r_t` in a row (`c_t` follows).
    pub const fn own_block(&self, q: usize) -> usize {
        self.prev * block_columns(q)
    }

    /// The first column of every group of `q` class scores in a row: each
    /// neighbour block's `c_nn` and the point's own `c_t`, in column order.
    pub fn score_columns(&self, q: usize) -> Vec<usize> {
        let own = self.own_block(q) + 1;
        let mut cols: Vec<usize> = (0..self.blocks())
            .map(|b| {
                let start = if b < self.prev {
                    b * block_columns(q)
                } else {
                    // The extra blocks come after r_t and c_t.
                    own + q + (b - self.prev) * block_columns(q)
                };
                start + 5
            })
            .collect();
        cols.push(own);
        cols.sort_unstable();
        cols
    }

    /// Offset of the block of the `rank`-th nearest point (1 = nearest) of
    /// previous frame t-j (j = 1..=K).
    pub fn prev_block(&self, q: usize, j: usize, rank: usize) -> usize {
        assert!((1..=self.prev).contains(&j) && (1..=self.neighbours).contains(&rank));
        if rank == 1 {
            (j - 1) * block_columns(q)
        } else {
            let extra = (j - 1) * (self.neighbours - 1) + (rank - 2);
            self.own_block(q) + q + 1 + extra * block_columns(q)
        }
    }

    /// Offset of the block of the `rank`-th nearest other point of frame t
    /// (1 = nearest).
    pub fn spatial_block(&self, q: usize, rank: usize) -> usize {
        assert!((1..=self.spatial).contains(&rank));
        let before = self.prev * self.neighbours + rank - 1;
        before * block_columns(q) + q + 1
    }

    /// Names of the columns, in order: the paper's (`u1.dx .. u1.c{q-1}`,
    /// .., `r_t`, `c0 .. c{q-1}`), then `u{j}.n{rank}.dx ..` for the further
    /// neighbours in previous frame t-j, then `s{rank}.dx ..` for the
    /// spatial ones.
    pub fn column_names(&self, q: usize) -> Vec<String> {
        let mut names = Vec::with_capacity(self.columns(q));
        let block = |names: &mut Vec<String>, prefix: &str| {
            for s in ["dx", "dy", "dz", "r_nn", "d"] {
                names.push(format!("{prefix}.{s}"));
            }
            names.extend((0..q).map(|c| format!("{prefix}.c{c}")));
        };
        for j in 1..=self.prev {
            block(&mut names, &format!("u{j}"));
        }
        names.push("r_t".into());
        names.extend((0..q).map(|c| format!("c{c}")));
        for j in 1..=self.prev {
            for rank in 2..=self.neighbours {
                block(&mut names, &format!("u{j}.n{rank}"));
            }
        }
        for rank in 1..=self.spatial {
            block(&mut names, &format!("s{rank}"));
        }
        names
    }

    /// The layout in words, for reports and `p2net features`.
    pub fn describe(&self, q: usize) -> String {
        let mut s = format!(
            "for u = t-1..t-{}: dx dy dz r_nn d c_nn[0..{q}] of the nearest point, then r_t c_t[0..{q}]",
            self.prev
        );
        if self.neighbours > 1 {
            s.push_str(&format!(
                "; then for u = t-1..t-{}: the same block for the 2nd..{}th nearest points",
                self.prev, self.neighbours
            ));
        }
        if self.spatial > 0 {
            s.push_str(&format!(
                "; then the same block for the {} nearest other points of frame t",
                self.spatial
            ));
        }
        s
    }
}
