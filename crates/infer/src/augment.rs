//! Score augmentation for P²Net training ([`ScoreAugment`]).
//!
//! A refiner is trained on the segmenter's scores of labelled frames, and
//! those are usually frames the segmenter itself was trained on, where it is
//! more often right and more confident than on new data. Trained on them as
//! they are, the refiner learns to copy the scores. Augmenting the scores
//! makes them look like a segmenter's on unseen frames: a temperature per
//! frame (over- or under-confident), the point's own top two classes
//! swapped on a fraction of the points (the confusions a segmenter makes),
//! and on another fraction the point's own scores replaced by uniform ones
//! (nothing known: the neighbours must decide).

use p2net_temporal::FeatureLayout;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// How the training scores are perturbed (all zero / one: not at all).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScoreAugment {
    /// Each frame's scores are raised to `1 / T`, `T` drawn log-uniformly
    /// from `[1 / temperature, temperature]` (1: off), and renormalised.
    pub temperature: f32,
    /// Fraction of points whose own two largest scores trade places.
    pub confusion: f32,
    /// Fraction of points whose own scores become uniform.
    pub drop: f32,
}

impl ScoreAugment {
    /// Augmentation that changes nothing.
    pub const NONE: ScoreAugment = ScoreAugment {
        temperature: 1.0,
        confusion: 0.0,
        drop: 0.0,
    };

    pub fn is_none(&self) -> bool {
        *self == ScoreAugment::NONE
    }

    pub fn validate(&self) -> Result<()> {
        let fraction = |v: f32| (0.0..=1.0).contains(&v);
        let valid = self.temperature.is_finite()
            && self.temperature >= 1.0
            && fraction(self.confusion)
            && fraction(self.drop)
            && self.confusion + self.drop <= 1.0;
        if !valid {
            return Err(ModelError::Input(format!(
                "score augmentation {self:?}: temperature must be >= 1, confusion and drop \
                 fractions in 0..1 that add up to at most 1"
            )));
        }
        Ok(())
    }

    /// Perturbs the `n` rows of a row-major feature matrix of `layout`
    /// (`q` classes) in place, reproducibly from `seed`.
    pub fn apply(
        &self,
        features: &mut [f32],
        n: usize,
        layout: &FeatureLayout,
        q: usize,
        seed: u64,
    ) {
        if self.is_none() || n == 0 {
            return;
        }
        let cols = layout.columns(q);
        assert_eq!(features.len(), n * cols, "an n x cols feature matrix");
        let groups = layout.score_columns(q);
        let own = layout.own_block(q) + 1;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let inv_t = if self.temperature > 1.0 {
            let ln = self.temperature.ln();
            1.0 / rng.random_range(-ln..=ln).exp()
        } else {
            1.0
        };
        for row in features.chunks_exact_mut(cols) {
            if inv_t != 1.0 {
                for &g in &groups {
                    sharpen(&mut row[g..g + q], inv_t);
                }
            }
            let u: f32 = rng.random();
            let scores = &mut row[own..own + q];
            if u < self.confusion {
                swap_top_two(scores);
            } else if u < self.confusion + self.drop {
                scores.fill(1.0 / q as f32);
            }
        }
    }
}

impl Default for ScoreAugment {
    fn default() -> ScoreAugment {
        ScoreAugment::NONE
    }
}

/// `p^(1/T)`, renormalised (unchanged where every score is 0).
fn sharpen(p: &mut [f32], inv_t: f32) {
    let mut sum = 0.0f32;
    for v in p.iter_mut() {
        *v = v.max(0.0).powf(inv_t);
        sum += *v;
    }
    if sum > 0.0 {
        p.iter_mut().for_each(|v| *v /= sum);
    }
}

/// The largest and the second largest score trade places (first index
/// wins ties, as argmax).
fn swap_top_two(p: &mut [f32]) {
    let (mut first, mut second) = (0, usize::MAX);
    for c in 1..p.len() {
        if p[c] > p[first] {
            second = first;
            first = c;
        } else if second == usize::MAX || p[c] > p[second] {
            second = c;
        }
    }
    if second != usize::MAX {
        p.swap(first, second);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn swaps_the_two_largest() {
        let mut p = [0.1, 0.6, 0.05, 0.25];
        swap_top_two(&mut p);
        assert_eq!(p, [0.1, 0.25, 0.05, 0.6]);
        let mut p = [0.7, 0.1, 0.2];
        swap_top_two(&mut p);
        assert_eq!(p, [0.2, 0.1, 0.7]);
    }

    #[test]
    fn sharpening_keeps_order_and_sums_to_one() {
        let mut p = [0.5, 0.3, 0.2];
        sharpen(&mut p, 2.0);
        let want = [0.25f32 / 0.38, 0.09 / 0.38, 0.04 / 0.38];
        for (a, b) in p.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "{p:?} vs {want:?}");
        }
    }

    /// On a 2-frame layout with q = 3: the confusion fraction of points has
    /// its own top two swapped, the drop fraction uniform own scores, and
    /// nothing else changes without a temperature; the same seed gives the
    /// same bits.
    #[test]
    fn perturbs_the_asked_fractions_of_own_scores_only() {
        let seed = 11;
        println!("seed {seed}");
        let layout = FeatureLayout::paper(2);
        let q = 3;
        let cols = layout.columns(q);
        let n = 20_000;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut original = Vec::with_capacity(n * cols);
        for _ in 0..n * cols {
            original.push(rng.random_range(0.0..1.0f32));
        }
        let own = layout.own_block(q) + 1;
        for row in original.chunks_exact_mut(cols) {
            row[own..own + q].copy_from_slice(&[0.6, 0.3, 0.1]);
        }
        let aug = ScoreAugment {
            temperature: 1.0,
            confusion: 0.2,
            drop: 0.1,
        };
        let mut x = original.clone();
        aug.apply(&mut x, n, &layout, q, seed);
        let (mut swapped, mut uniform) = (0, 0);
        for (a, b) in x.chunks_exact(cols).zip(original.chunks_exact(cols)) {
            assert_eq!(a[..own], b[..own]);
            let s = &a[own..own + q];
            if s == [0.3, 0.6, 0.1] {
                swapped += 1;
            } else if s.iter().all(|&v| v == 1.0 / 3.0) {
                uniform += 1;
            } else {
                assert_eq!(s, &b[own..own + q]);
            }
        }
        let (fs, fu) = (swapped as f64 / n as f64, uniform as f64 / n as f64);
        assert!(
            (fs - 0.2).abs() < 0.01 && (fu - 0.1).abs() < 0.01,
            "{fs} {fu}"
        );
        let mut again = original.clone();
        aug.apply(&mut again, n, &layout, q, seed);
        assert!(
            x.iter()
                .zip(&again)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        let hot = ScoreAugment {
            temperature: 3.0,
            ..ScoreAugment::NONE
        };
        let mut t = original.clone();
        hot.apply(&mut t, n, &layout, q, seed);
        // Every score group still sums to 1 (the own ones did; the others
        // are renormalised), the other columns are untouched.
        let groups = layout.score_columns(q);
        for (a, b) in t.chunks_exact(cols).zip(original.chunks_exact(cols)) {
            for c in 0..cols {
                if !groups.iter().any(|&g| (g..g + q).contains(&c)) {
                    assert_eq!(a[c], b[c]);
                }
            }
            for &g in &groups {
                let s: f32 = a[g..g + q].iter().sum();
                assert!((s - 1.0).abs() < 1e-5);
            }
        }
        assert!(
            ScoreAugment {
                temperature: 0.5,
                ..ScoreAugment::NONE
            }
            .validate()
            .is_err()
        );
        assert!(
            ScoreAugment {
                confusion: 0.7,
                drop: 0.4,
                ..ScoreAugment::NONE
            }
            .validate()
            .is_err()
        );
    }
}
