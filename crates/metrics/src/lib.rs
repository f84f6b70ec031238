//! The official SemanticKITTI semantic-segmentation metric
//! (`evaluate_semantics.py`, numpy backend), point for point.
//!
//! One confusion matrix over every point of every frame (`conf[pred][gt]`,
//! train ids); columns of ignored ground-truth classes are zeroed before the
//! statistics, rows are not; IoU = tp / (tp + fp + fn + 1e-15); mIoU is the
//! plain mean over the scored classes, absent ones included as 0; accuracy
//! leaves out points predicted as an ignored class.

mod eval;

pub use eval::{EvalError, EvalSummary, add_raw_labels, evaluate_dataset, evaluate_frame_files};

use serde::Serialize;

/// `conf[pred * q + gt]`: how many points of ground-truth class `gt` were
/// predicted as `pred` (train ids).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfusionMatrix {
    q: usize,
    counts: Vec<u64>,
}

impl ConfusionMatrix {
    pub fn new(q: usize) -> ConfusionMatrix {
        ConfusionMatrix {
            q,
            counts: vec![0; q * q],
        }
    }

    pub fn num_classes(&self) -> usize {
        self.q
    }

    pub fn add(&mut self, pred: usize, gt: usize) {
        self.counts[pred * self.q + gt] += 1;
    }

    pub fn add_all(&mut self, pred: &[u32], gt: &[u32]) {
        assert_eq!(
            pred.len(),
            gt.len(),
            "prediction and ground truth differ in length"
        );
        for (p, g) in pred.iter().zip(gt) {
            self.add(*p as usize, *g as usize);
        }
    }

    pub fn get(&self, pred: usize, gt: usize) -> u64 {
        self.counts[pred * self.q + gt]
    }

    pub fn merge(&mut self, other: &ConfusionMatrix) {
        assert_eq!(self.q, other.q, "confusion matrices of different sizes");
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
    }

    /// The official statistics. `ignore[c]` marks train ids whose ground-truth
    /// column is dropped and which are left out of the means.
    pub fn report(&self, ignore: &[bool]) -> MetricReport {
        let q = self.q;
        assert_eq!(ignore.len(), q, "one ignore flag per class");
        let conf = |p: usize, g: usize| if ignore[g] { 0 } else { self.get(p, g) };
        let mut tp = vec![0u64; q];
        let mut fp = vec![0u64; q];
        let mut fn_ = vec![0u64; q];
        for c in 0..q {
            tp[c] = conf(c, c);
            let row: u64 = (0..q).map(|g| conf(c, g)).sum();
            let col: u64 = (0..q).map(|p| conf(p, c)).sum();
            fp[c] = row - tp[c];
            fn_[c] = col - tp[c];
        }
        let iou: Vec<f64> = (0..q)
            .map(|c| tp[c] as f64 / (tp[c] as f64 + fp[c] as f64 + fn_[c] as f64 + 1e-15))
            .collect();
        let scored: Vec<usize> = (0..q).filter(|c| !ignore[*c]).collect();
        let miou = scored.iter().map(|c| iou[*c]).sum::<f64>() / scored.len() as f64;
        let total_tp: u64 = tp.iter().sum();
        let denom: u64 = scored.iter().map(|c| tp[*c] + fp[*c]).sum();
        let acc = total_tp as f64 / (denom as f64 + 1e-15);
        // Valid ground truth, predicted as an ignored class: a false
        // negative for IoU, invisible to accuracy.
        let predicted_ignored: u64 = (0..q)
            .filter(|p| ignore[*p])
            .flat_map(|p| scored.iter().map(move |g| (p, *g)))
            .map(|(p, g)| self.get(p, g))
            .sum();
        let valid_points: u64 = scored
            .iter()
            .map(|g| (0..q).map(|p| self.get(p, *g)).sum::<u64>())
            .sum();
        MetricReport {
            miou,
            acc,
            iou,
            tp,
            fp,
            fn_,
            scored,
            valid_points,
            predicted_ignored,
        }
    }
}

/// The statistics of a confusion matrix, indexed by train id.
#[derive(Debug, Clone, Serialize)]
pub struct MetricReport {
    pub miou: f64,
    pub acc: f64,
    pub iou: Vec<f64>,
    pub tp: Vec<u64>,
    pub fp: Vec<u64>,
    #[serde(rename = "fn")]
    pub fn_: Vec<u64>,
    /// The train ids the means run over.
    pub scored: Vec<usize>,
    /// Points whose ground truth is a scored class.
    pub valid_points: u64,
    /// Of those, how many were predicted as an ignored class.
    pub predicted_ignored: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ignore0(q: usize) -> Vec<bool> {
        (0..q).map(|c| c == 0).collect()
    }

    #[test]
    fn perfect_prediction() {
        let mut m = ConfusionMatrix::new(3);
        m.add_all(&[1, 2, 2], &[1, 2, 2]);
        let r = m.report(&ignore0(3));
        assert!((r.miou - 1.0).abs() < 1e-12);
        assert!((r.acc - 1.0).abs() < 1e-12);
    }

    #[test]
    fn unlabeled_ground_truth_is_dropped_whatever_the_prediction() {
        let mut m = ConfusionMatrix::new(3);
        m.add_all(&[1, 2], &[1, 2]);
        let before = m.report(&ignore0(3));
        m.add_all(&[1, 2, 0], &[0, 0, 0]);
        let after = m.report(&ignore0(3));
        assert_eq!(before.iou, after.iou);
        assert_eq!(before.acc, after.acc);
        assert_eq!(after.fp, vec![0, 0, 0]);
    }

    #[test]
    fn predicting_ignored_is_a_false_negative_but_not_in_accuracy() {
        // GT class 1 twice: once right, once predicted 0.
        let mut m = ConfusionMatrix::new(3);
        m.add_all(&[1, 0], &[1, 1]);
        let r = m.report(&ignore0(3));
        // IoU_1 = 1 / (1 + 0 + 1); class 2 absent everywhere -> 0.
        assert!((r.iou[1] - 0.5).abs() < 1e-12);
        assert_eq!(r.iou[2], 0.0);
        assert!((r.miou - 0.25).abs() < 1e-12);
        // Accuracy: 1 / (tp + fp over classes 1, 2) = 1 / 1.
        assert!((r.acc - 1.0).abs() < 1e-12);
        assert_eq!(r.predicted_ignored, 1);
        assert_eq!(r.valid_points, 2);
    }

    #[test]
    fn wrong_class_is_fp_and_fn() {
        // GT 1 predicted 2: FN of 1, FP of 2.
        let mut m = ConfusionMatrix::new(3);
        m.add_all(&[1, 2, 2], &[1, 1, 2]);
        let r = m.report(&ignore0(3));
        assert_eq!((r.tp[1], r.fp[1], r.fn_[1]), (1, 0, 1));
        assert_eq!((r.tp[2], r.fp[2], r.fn_[2]), (1, 1, 0));
        assert!((r.iou[1] - 0.5).abs() < 1e-12);
        assert!((r.iou[2] - 0.5).abs() < 1e-12);
        assert!((r.acc - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn class_with_predictions_but_no_ground_truth_gets_zero() {
        let mut m = ConfusionMatrix::new(4);
        m.add_all(&[1, 3], &[1, 1]);
        let r = m.report(&ignore0(4));
        assert_eq!(r.iou[3], 0.0);
        assert_eq!(r.iou[2], 0.0);
        assert!((r.iou[1] - 0.5).abs() < 1e-12);
        assert!((r.miou - 0.5 / 3.0).abs() < 1e-12);
        assert!((r.acc - 0.5).abs() < 1e-12);
    }

    #[test]
    fn empty_matrix_gives_zeros_not_nan() {
        let r = ConfusionMatrix::new(3).report(&ignore0(3));
        assert_eq!(r.miou, 0.0);
        assert_eq!(r.acc, 0.0);
    }
}
