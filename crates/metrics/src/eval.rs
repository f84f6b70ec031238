use std::path::{Path, PathBuf};

use p2net_kitti::{Dataset, KittiError, LabelConfig, RawToTrain, list_frames, read_labels};
use rayon::prelude::*;

use crate::{ConfusionMatrix, MetricReport};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error("{path}: sequence has no ground truth (labels/ is missing or empty)")]
    NoGroundTruth { path: PathBuf },
    #[error("{path}: prediction missing (ground truth {gt} exists)")]
    MissingPrediction { path: PathBuf, gt: PathBuf },
    #[error("{path}: prediction has no ground truth to pair with ({gt} does not exist)")]
    ExtraPrediction { path: PathBuf, gt: PathBuf },
    #[error("{path}: {pred} points predicted, but the ground truth has {gt}")]
    CountMismatch {
        path: PathBuf,
        pred: usize,
        gt: usize,
    },
    #[error(
        "{path}: point {index} has raw id {id}, outside the label config's lookup table (ids below {table}); the official evaluator would crash here"
    )]
    RawIdOutOfRange {
        path: PathBuf,
        index: usize,
        id: u32,
        table: usize,
    },
}

/// What `p2net eval` reports.
#[derive(Debug, Clone)]
pub struct EvalSummary {
    pub report: MetricReport,
    pub confusion: ConfusionMatrix,
    pub frames: usize,
    /// Every ground-truth point read, unlabeled ones included.
    pub points: u64,
}

/// Maps raw labels (instance bits dropped) to train ids with the official
/// lookup table ([`RawToTrain::train_ids`], the rule of every ground-truth
/// reader).
fn to_train_ids(lut: &RawToTrain, labels: &[u32], path: &Path) -> Result<Vec<u32>, EvalError> {
    lut.train_ids(labels, path).map_err(|e| match e {
        KittiError::RawIdOutOfRange {
            path,
            index,
            id,
            table,
        } => EvalError::RawIdOutOfRange {
            path,
            index,
            id,
            table,
        },
        e => EvalError::Kitti(e),
    })
}

/// Adds one frame (ground truth and prediction `.label` files, raw ids) to
/// `conf`. The counts must agree.
pub fn evaluate_frame_files(
    conf: &mut ConfusionMatrix,
    lut: &RawToTrain,
    gt_path: &Path,
    pred_path: &Path,
) -> Result<u64, EvalError> {
    let gt = read_labels(gt_path, None)?;
    let pred = read_labels(pred_path, None)?;
    add_raw_labels(conf, lut, &gt, &pred, gt_path, pred_path)
}

/// Adds one frame of raw labels (ground truth and prediction, instance
/// bits allowed) to `conf`, as the official evaluator does. The paths name
/// the two sources in errors. Returns the number of points.
pub fn add_raw_labels(
    conf: &mut ConfusionMatrix,
    lut: &RawToTrain,
    gt: &[u32],
    pred: &[u32],
    gt_path: &Path,
    pred_path: &Path,
) -> Result<u64, EvalError> {
    if pred.len() != gt.len() {
        return Err(EvalError::CountMismatch {
            path: pred_path.to_path_buf(),
            pred: pred.len(),
            gt: gt.len(),
        });
    }
    let gt = to_train_ids(lut, gt, gt_path)?;
    let pred = to_train_ids(lut, pred, pred_path)?;
    conf.add_all(&pred, &gt);
    Ok(gt.len() as u64)
}

/// The official metric over `sequences`: ground truth from
/// `dataset/sequences/XX/labels/`, predictions from
/// `predictions/sequences/XX/predictions/`, paired by file name. A missing
/// or extra prediction is an error. `progress` is called once per frame.
pub fn evaluate_dataset(
    dataset: &Dataset,
    predictions: &Dataset,
    sequences: &[String],
    config: &LabelConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<EvalSummary, EvalError> {
    let lut = config.raw_to_train();
    let mut pairs = Vec::new();
    for id in sequences {
        let label_dir = dataset.sequence_dir(id).join("labels");
        // Scans are optional for scoring (the official tool never reads
        // them), but a sequence with neither scans nor labels is an error.
        let seq = match dataset.sequence(id) {
            Ok(seq) => Some(seq),
            Err(_) if label_dir.is_dir() => None,
            Err(e) => return Err(e.into()),
        };
        let pred_dir = predictions.sequence_dir(id).join("predictions");
        let gt_frames = list_frames(&label_dir, "label")?;
        if gt_frames.is_empty() {
            return Err(EvalError::NoGroundTruth { path: label_dir });
        }
        let pred_frames = list_frames(&pred_dir, "label")?;
        let gt_path = |f: u32| label_dir.join(p2net_kitti::frame_file_name(f, "label"));
        let pred_path = |f: u32| pred_dir.join(p2net_kitti::frame_file_name(f, "label"));
        if let Some(f) = gt_frames
            .iter()
            .find(|f| pred_frames.binary_search(f).is_err())
        {
            return Err(EvalError::MissingPrediction {
                path: pred_path(*f),
                gt: gt_path(*f),
            });
        }
        if let Some(f) = pred_frames
            .iter()
            .find(|f| gt_frames.binary_search(f).is_err())
        {
            return Err(EvalError::ExtraPrediction {
                path: pred_path(*f),
                gt: gt_path(*f),
            });
        }
        for f in gt_frames {
            let scan = seq.as_ref().map(|s| s.scan_path(f));
            pairs.push((gt_path(f), pred_path(f), scan));
        }
    }
    let q = config.num_classes();
    let per_frame: Vec<Result<(ConfusionMatrix, u64), EvalError>> = pairs
        .par_iter()
        .map(|(gt, pred, scan)| {
            let mut conf = ConfusionMatrix::new(q);
            let points = evaluate_frame_files(&mut conf, &lut, gt, pred)?;
            // The official tool never looks at scans; we do, because labels
            // that do not match their scan are a broken dataset.
            if let Some(scan) = scan
                && let Ok(meta) = std::fs::metadata(scan)
                && meta.len() / 16 != points
            {
                return Err(KittiError::LabelCount {
                    path: gt.clone(),
                    found: points as usize,
                    expected: (meta.len() / 16) as usize,
                }
                .into());
            }
            progress();
            Ok((conf, points))
        })
        .collect();
    let mut confusion = ConfusionMatrix::new(q);
    let mut points = 0;
    for r in per_frame {
        let (c, n) = r?;
        confusion.merge(&c);
        points += n;
    }
    let report = confusion.report(&config.learning_ignore);
    Ok(EvalSummary {
        report,
        confusion,
        frames: pairs.len(),
        points,
    })
}
