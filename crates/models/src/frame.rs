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
        };
        for p in parts {
            all.n += p.n;
            all.features.extend(p.features);
            all.labels.extend(p.labels);
        }
        Ok(all)
    }
}
