use std::sync::Arc;

use glam::DVec3;
use rayon::prelude::*;

use crate::align::transform;
use crate::frame::{Correspondences, Frame};
use crate::layout::{FeatureLayout, block_columns};

/// The P²Net input of one frame: `n` rows of `cols` float32, row-major, in
/// the order of [`FeatureLayout`] (the paper's, DESIGN.md: for u = t-1 ..
/// t-K: `dx, dy, dz, r_nn, d, c_nn[0..q]`, then `r_t, c_t[0..q]`; a
/// variant's extra blocks after that). `dx = x_nn - x_t` in frame t
/// coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    pub n: usize,
    pub cols: usize,
    pub k: usize,
    pub q: usize,
    pub layout: FeatureLayout,
    /// The frame's points the rows are (row r: point `rows[r]`); `None`:
    /// row i is point i, every point.
    pub rows: Option<Arc<[u32]>>,
    pub data: Vec<f32>,
}

impl Features {
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    /// Offset of the (nearest neighbour's) block of previous frame t-j
    /// (j = 1..=k) in a row.
    pub fn prev_block(&self, j: usize) -> usize {
        self.layout.prev_block(self.q, j, 1)
    }

    /// The matrix as a `Scores` value (n rows of `cols` values), e.g. to
    /// write it with `p2net_kitti::write_scores`.
    pub fn into_matrix(self) -> p2net_kitti::Scores {
        p2net_kitti::Scores::new(self.n, self.cols, self.data)
    }

    /// Offset of `r_t` in a row (`c_t` follows).
    pub fn own_block(&self) -> usize {
        self.layout.own_block(self.q)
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
            layout: FeatureLayout::paper(0),
            rows: None,
            data: Vec::new(),
        }
    }
}

/// One neighbour block: `dx, dy, dz, r_nn, d, c_nn[0..q]` of point `m` of
/// `frame`, moved into frame t with `t_from_u`, relative to `pt`.
#[inline]
fn write_block(block: &mut [f32], frame: &Frame, t_from_u: &glam::DMat4, m: usize, pt: DVec3) {
    let q = frame.scores.q;
    let nn = transform(t_from_u, &frame.scan.xyz[m]);
    let dv = nn - pt;
    block[0] = dv.x as f32;
    block[1] = dv.y as f32;
    block[2] = dv.z as f32;
    block[3] = frame.scan.remission[m];
    block[4] = dv.length() as f32;
    block[5..5 + q].copy_from_slice(&frame.scores.data[m * q..(m + 1) * q]);
}

/// The paper's part of point `i`'s feature row (the previous-frame nearest
/// blocks, then `r_t, c_t`: the first `FeatureLayout::paper(k).columns(q)`
/// values, all a skip rule reads) into `row`.
pub fn paper_row(current: &Frame, corr: &Correspondences, i: usize, row: &mut [f32]) {
    let q = current.scores.q;
    let bc = block_columns(q);
    let p = &current.scan.xyz[i];
    let pt = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    write_paper_part(current, corr, i, pt, bc, row);
}

/// [`paper_row`] with the point and block width at hand; returns the
/// columns written.
#[inline]
fn write_paper_part(
    current: &Frame,
    corr: &Correspondences,
    i: usize,
    pt: DVec3,
    bc: usize,
    row: &mut [f32],
) -> usize {
    let q = current.scores.q;
    let mut off = 0;
    for slot in &corr.slots {
        let m = slot.neighbours.index[i] as usize;
        write_block(&mut row[off..off + bc], &slot.frame, &slot.t_from_u, m, pt);
        off += bc;
    }
    row[off] = current.scan.remission[i];
    row[off + 1..off + 1 + q].copy_from_slice(&current.scores.data[i * q..(i + 1) * q]);
    off + q + 1
}

/// Fills `out` with the rows of the points `corr.rows` (every point when
/// `None`); its buffer is reused: every value is overwritten.
pub(crate) fn build_features(current: &Frame, corr: &Correspondences, out: &mut Features) {
    let q = current.scores.q;
    let layout = corr.layout();
    let k = layout.prev;
    let cols = layout.columns(q);
    let bc = block_columns(q);
    // The paper's rows end after the own block (no per-row checks for
    // the variants' blocks on the paper's path).
    let paper = layout.is_paper();
    let rows = corr.rows.as_deref();
    let n = rows.map_or(current.len(), |r| r.len());
    let data = &mut out.data;
    data.resize(n * cols, 0.0);
    let xyz = &current.scan.xyz;
    data.par_chunks_mut(ROWS * cols)
        .enumerate()
        .for_each(|(chunk, out_rows)| {
            let start = chunk * ROWS;
            for (r, row) in out_rows.chunks_exact_mut(cols).enumerate() {
                // Row r of the matrix: point i of the frame; the variant
                // neighbours are listed by row.
                let r = start + r;
                let i = rows.map_or(r, |rows| rows[r] as usize);
                let p = &xyz[i];
                let pt = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                let mut off = write_paper_part(current, corr, i, pt, bc, row);
                if paper {
                    continue;
                }
                for slot in &corr.slots {
                    if let Some(more) = &slot.more {
                        for &m in more.of(r) {
                            let b = &mut row[off..off + bc];
                            write_block(b, &slot.frame, &slot.t_from_u, m as usize, pt);
                            off += bc;
                        }
                    }
                }
                if let Some(spatial) = &corr.spatial {
                    for &m in spatial.of(r) {
                        let b = &mut row[off..off + bc];
                        write_block(b, current, &glam::DMat4::IDENTITY, m as usize, pt);
                        off += bc;
                    }
                }
                debug_assert_eq!(off, cols);
            }
        });
    out.n = n;
    out.cols = cols;
    out.k = k;
    out.q = q;
    out.layout = layout;
    out.rows = corr.rows.clone();
}
