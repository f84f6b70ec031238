//! [`TrainFrame`]: what P²Net trains on, one frame's (or one step's
//! stacked frames') features and labels.

use std::sync::Arc;

use crate::ScoreHead;
use crate::engine::{Batch, PointSampler};

/// One training frame (or the stacked frames of a step): a row-major
/// `n x cols` feature matrix and the ground-truth train id of every row
/// (0 = ignored).
#[derive(Clone, Debug, Default)]
pub struct TrainFrame {
    pub n: usize,
    pub cols: usize,
    pub features: Vec<f32>,
    pub labels: Vec<u32>,
    /// The run's loss weight per train id (`TrainSettings::class_weights`),
    /// set by [`train`] on every frame; `None`: unweighted.
    pub class_weights: Option<Arc<[f32]>>,
    /// The run's head ([`NetConfig::score_head`]), set by [`train`] on
    /// every frame: the loss is taken of its logits.
    pub head: ScoreHead,
    /// A teacher's probabilities to learn beside the labels (`p2net
    /// distill`); `None`: the labels alone.
    pub soft: Option<SoftTargets>,
}

/// Soft targets of every row: a teacher network's probabilities. The loss
/// of a labelled row is `(1 - weight) CE(label) + weight CE(probs)`, so a
/// student learns the teacher's refinement where it is unsure and the
/// ground truth everywhere.
#[derive(Clone, Debug, PartialEq)]
pub struct SoftTargets {
    /// `n x q`, row-major.
    pub probs: Vec<f32>,
    /// Classes per row.
    pub q: usize,
    /// The teacher's share of the loss, in `[0, 1]`.
    pub weight: f32,
}

impl TrainFrame {
    /// The rows `keep` of this frame.
    pub fn select(&self, keep: &[usize]) -> TrainFrame {
        let mut features = Vec::with_capacity(keep.len() * self.cols);
        for &i in keep {
            features.extend_from_slice(&self.features[i * self.cols..(i + 1) * self.cols]);
        }
        TrainFrame {
            n: keep.len(),
            cols: self.cols,
            features,
            labels: keep.iter().map(|&i| self.labels[i]).collect(),
            class_weights: self.class_weights.clone(),
            head: self.head.clone(),
            soft: self.soft.as_ref().map(|s| SoftTargets {
                probs: keep
                    .iter()
                    .flat_map(|&i| s.probs[i * s.q..(i + 1) * s.q].iter().copied())
                    .collect(),
                q: s.q,
                weight: s.weight,
            }),
        }
    }
}

impl PointSampler {
    /// `frame` reduced to the picked points.
    pub fn apply(&self, frame: TrainFrame) -> TrainFrame {
        match self.pick(frame.n) {
            None => frame,
            Some(keep) => frame.select(&keep),
        }
    }
}

impl Batch for TrainFrame {
    fn points(&self) -> usize {
        self.n
    }

    fn trainable(&self) -> bool {
        self.n >= 2 && self.labels.iter().any(|&l| l != 0)
    }

    fn concat(parts: Vec<TrainFrame>) -> std::result::Result<TrainFrame, String> {
        let cols = parts.first().map_or(0, |p| p.cols);
        let mut all = TrainFrame {
            n: 0,
            cols,
            features: Vec::with_capacity(parts.iter().map(|p| p.features.len()).sum()),
            labels: Vec::with_capacity(parts.iter().map(|p| p.n).sum()),
            class_weights: parts.first().and_then(|p| p.class_weights.clone()),
            head: parts.first().map(|p| p.head.clone()).unwrap_or_default(),
            soft: parts.first().and_then(|p| {
                p.soft.as_ref().map(|s| SoftTargets {
                    probs: Vec::new(),
                    q: s.q,
                    weight: s.weight,
                })
            }),
        };
        for p in parts {
            all.n += p.n;
            all.features.extend(p.features);
            all.labels.extend(p.labels);
            match (&mut all.soft, p.soft) {
                (None, None) => {}
                (Some(a), Some(s)) if a.q == s.q && a.weight == s.weight => a.probs.extend(s.probs),
                _ => return Err("frames with and without the same soft targets".into()),
            }
        }
        Ok(all)
    }
}
