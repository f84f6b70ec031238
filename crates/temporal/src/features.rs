use glam::DVec3;
use rayon::prelude::*;

use crate::align::transform;
use crate::stream::{Correspondences, Frame};

/// Columns of the P²Net feature with `k` previous frames and `q` classes:
/// `k * (q + 5) + q + 1` (3q + 11 for k = 2).
pub const fn feature_columns(q: usize, k: usize) -> usize {
    k * (q + 5) + q + 1
}

/// Names of the feature columns, in order: `u1.dx, u1.dy, u1.dz, u1.r_nn,
/// u1.d, u1.c0 .. u1.c{q-1}, u2...., r_t, c0 .. c{q-1}` (`uj` = frame t-j).
pub fn feature_column_names(q: usize, k: usize) -> Vec<String> {
    let mut names = Vec::with_capacity(feature_columns(q, k));
    for j in 1..=k {
        for s in ["dx", "dy", "dz", "r_nn", "d"] {
            names.push(format!("u{j}.{s}"));
        }
        names.extend((0..q).map(|c| format!("u{j}.c{c}")));
    }
    names.push("r_t".into());
    names.extend((0..q).map(|c| format!("c{c}")));
    names
}

/// The P²Net input of one frame: `n` rows of `cols` float32, row-major, in
/// the order of DESIGN.md: for u = t-1 .. t-K: `dx, dy, dz, r_nn, d,
/// c_nn[0..q]`, then `r_t, c_t[0..q]`. `dx = x_nn - x_t` in frame t
/// coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    pub n: usize,
    pub cols: usize,
    pub k: usize,
    pub q: usize,
    pub data: Vec<f32>,
}

impl Features {
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    /// Offset of the block of previous frame t-j (j = 1..=k) in a row.
    pub fn prev_block(&self, j: usize) -> usize {
        assert!((1..=self.k).contains(&j));
        (j - 1) * (self.q + 5)
    }

    /// The matrix as a `Scores` value (n rows of `cols` values), e.g. to
    /// write it with `p2net_kitti::write_scores`.
    pub fn into_matrix(self) -> p2net_kitti::Scores {
        p2net_kitti::Scores::new(self.n, self.cols, self.data)
    }

    /// Offset of `r_t` in a row (`c_t` follows).
    pub fn own_block(&self) -> usize {
        self.k * (self.q + 5)
    }
}

/// Rows per rayon task when filling the matrix.
const ROWS: usize = 1024;

impl Features {
    /// An empty matrix, to be filled by `StreamStep::features_into` (which
    /// reuses its buffer from frame to frame).
    pub fn empty() -> Features {
        Features {
            n: 0,
            cols: 0,
            k: 0,
            q: 0,
            data: Vec::new(),
        }
    }
}

/// Fills `out` (its buffer is reused: every value is overwritten).
pub(crate) fn build_features(current: &Frame, corr: &Correspondences, out: &mut Features) {
    let n = current.len();
    let q = current.scores.q;
    let k = corr.slots.len();
    let cols = feature_columns(q, k);
    let data = &mut out.data;
    data.resize(n * cols, 0.0);
    let xyz = &current.scan.xyz;
    let rem = &current.scan.remission;
    let sc = &current.scores.data;
    data.par_chunks_mut(ROWS * cols)
        .enumerate()
        .for_each(|(chunk, rows)| {
            let start = chunk * ROWS;
            for (r, row) in rows.chunks_exact_mut(cols).enumerate() {
                let i = start + r;
                let p = &xyz[i];
                let pt = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                let mut off = 0;
                for slot in &corr.slots {
                    let prev = &*slot.frame;
                    let m = slot.neighbours.index[i] as usize;
                    let nn = transform(&slot.t_from_u, &prev.scan.xyz[m]);
                    let dv = nn - pt;
                    row[off] = dv.x as f32;
                    row[off + 1] = dv.y as f32;
                    row[off + 2] = dv.z as f32;
                    row[off + 3] = prev.scan.remission[m];
                    row[off + 4] = dv.length() as f32;
                    row[off + 5..off + 5 + q]
                        .copy_from_slice(&prev.scores.data[m * q..(m + 1) * q]);
                    off += q + 5;
                }
                row[off] = rem[i];
                row[off + 1..off + 1 + q].copy_from_slice(&sc[i * q..(i + 1) * q]);
            }
        });
    out.n = n;
    out.cols = cols;
    out.k = k;
    out.q = q;
}
