//! Skipping settled points: where the segmenter and every previous-frame
//! neighbour already agree on a class with high confidence and the
//! neighbours are close, the network rarely changes the label, so the point
//! keeps its own scores and the network runs on the others only.
//!
//! A rule is read off the feature row alone (DESIGN.md order: for each
//! previous frame `dx, dy, dz, r_nn, d, c_nn[0..q]`, then `r_t, c_t[0..q]`),
//! so that the same rule applies to any source of features. Argmaxes are
//! over the valid classes `1..q` (train id 0 is never a refined label).

use serde::{Deserialize, Serialize};

/// Skip a point when the argmax (over classes `1..q`) of its own scores and
/// of each neighbour's scores is the same class, each of those K + 1
/// maxima is at least `min_confidence`, and every neighbour lies within
/// `max_dist` metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkipRule {
    pub min_confidence: f32,
    pub max_dist: f32,
}

/// The rules `p2net calibrate` tries, loosest first within each distance.
pub const CONFIDENCE_GRID: [f32; 10] = [0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 0.98, 0.99, 0.995];
pub const DISTANCE_GRID: [f32; 4] = [0.1, 0.25, 0.5, 1.0];

/// The class and smallest confidence shared by the point and all its
/// neighbours, with the largest neighbour distance; `None` when the K + 1
/// argmaxes disagree.
pub fn agreement(row: &[f32], q: usize, k: usize) -> Option<(usize, f32, f32)> {
    let (class, mut conf) = valid_argmax(own_scores(row, q, k));
    let mut far = 0.0f32;
    for j in 0..k {
        let block = nearest_block(row, q, j);
        let (c, p) = valid_argmax(&block[5..]);
        if c != class {
            return None;
        }
        conf = conf.min(p);
        far = far.max(block[4]);
    }
    Some((class, conf, far))
}

/// The point's own scores in a feature row of `k` previous frames.
fn own_scores(row: &[f32], q: usize, k: usize) -> &[f32] {
    &row[k * (q + 5) + 1..k * (q + 5) + 1 + q]
}

/// The block of the nearest point in previous frame `j + 1`: offset x, y,
/// z, remission, distance, then its `q` scores.
fn nearest_block(row: &[f32], q: usize, j: usize) -> &[f32] {
    &row[j * (q + 5)..(j + 1) * (q + 5)]
}

/// [`p2net_kitti::valid_argmax`] and its score.
fn valid_argmax(p: &[f32]) -> (usize, f32) {
    let best = p2net_kitti::valid_argmax(p);
    (best, p[best])
}

impl SkipRule {
    /// Whether the rule skips a point whose [`agreement`] is `agreed`.
    pub fn skips(&self, agreed: Option<(usize, f32, f32)>) -> bool {
        match agreed {
            Some((_, conf, far)) => conf >= self.min_confidence && far <= self.max_dist,
            None => false,
        }
    }

    /// Which rows of a feature matrix (`n x cols`) the rule skips.
    pub fn mask(&self, features: &[f32], cols: usize, q: usize, k: usize) -> Vec<bool> {
        use rayon::prelude::*;
        features
            .par_chunks_exact(cols)
            .map(|row| self.skips_row(row, q, k))
            .collect()
    }

    /// `self.skips(agreement(row, q, k))`, stopping at the first score
    /// group that fails the rule (most rows fail at the point's own).
    pub fn skips_row(&self, row: &[f32], q: usize, k: usize) -> bool {
        let own = own_scores(row, q, k);
        if !self.may_skip(own) {
            return false;
        }
        let (class, _) = valid_argmax(own);
        (0..k).all(|j| {
            let block = nearest_block(row, q, j);
            let (c, p) = valid_argmax(&block[5..]);
            c == class && p >= self.min_confidence && block[4] <= self.max_dist
        })
    }

    /// Whether a point with segmenter scores `own` (`q` values) passes
    /// the rule's first test, its own confidence: a point that fails it is
    /// never skipped, whatever its neighbours (most points fail here, so a
    /// caller can decide them before building their feature rows).
    pub fn may_skip(&self, own: &[f32]) -> bool {
        valid_argmax(own).1 >= self.min_confidence
    }

    pub fn describe(&self) -> String {
        format!(
            "segmenter and all neighbours agree with confidence >= {}, neighbours within {} m",
            self.min_confidence, self.max_dist
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The early-exit check is the rule applied to [`agreement`], on rows
    /// built to agree, to disagree at each group, and at the thresholds.
    #[test]
    fn skips_row_is_the_rule_on_agreement() {
        let (q, k) = (4usize, 2usize);
        let cols = k * (q + 5) + 1 + q;
        let seed = 3u64;
        println!("seed {seed}");
        let mut s = seed;
        let mut unit = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let rule = SkipRule {
            min_confidence: 0.5,
            max_dist: 0.25,
        };
        let (mut skipped, mut kept) = (0, 0);
        for _ in 0..20_000 {
            let mut row = vec![0.0f32; cols];
            let class = 1 + (unit() * 3.0) as usize;
            let group = |g: &mut [f32], unit: &mut dyn FnMut() -> f32| {
                for v in g.iter_mut() {
                    *v = unit() * 0.3;
                }
                // Mostly the same class on top, at or around the threshold.
                let top = if unit() < 0.9 {
                    class
                } else {
                    1 + (unit() * 3.0) as usize
                };
                g[top] = [0.5, 0.49, 0.8][(unit() * 3.0) as usize];
            };
            for j in 0..k {
                let b = &mut row[j * (q + 5)..(j + 1) * (q + 5)];
                b[4] = [0.25, 0.26, 0.1][(unit() * 3.0) as usize];
                group(&mut b[5..], &mut unit);
            }
            group(&mut row[k * (q + 5) + 1..], &mut unit);
            let want = rule.skips(agreement(&row, q, k));
            assert_eq!(rule.skips_row(&row, q, k), want, "{row:?}");
            // A point failing the first test is never skipped.
            assert!(rule.may_skip(own_scores(&row, q, k)) || !want, "{row:?}");
            if want {
                skipped += 1;
            } else {
                kept += 1;
            }
        }
        assert!(
            skipped > 1000 && kept > 1000,
            "{skipped} skipped, {kept} kept"
        );
    }
}
