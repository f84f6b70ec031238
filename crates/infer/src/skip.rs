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
    let own = &row[k * (q + 5) + 1..k * (q + 5) + 1 + q];
    let (class, mut conf) = valid_argmax(own);
    let mut far = 0.0f32;
    for j in 0..k {
        let block = &row[j * (q + 5)..(j + 1) * (q + 5)];
        let (c, p) = valid_argmax(&block[5..]);
        if c != class {
            return None;
        }
        conf = conf.min(p);
        far = far.max(block[4]);
    }
    Some((class, conf, far))
}

fn valid_argmax(p: &[f32]) -> (usize, f32) {
    let mut best = 1;
    for c in 2..p.len() {
        if p[c] > p[best] {
            best = c;
        }
    }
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
            .map(|row| self.skips(agreement(row, q, k)))
            .collect()
    }

    pub fn describe(&self) -> String {
        format!(
            "segmenter and all neighbours agree with confidence >= {}, neighbours within {} m",
            self.min_confidence, self.max_dist
        )
    }
}
