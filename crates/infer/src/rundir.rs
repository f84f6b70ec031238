//! What inference reads of the run directory every network trains into:
//! `config.json` ([`RunConfig`]) and the names of its files
//! (`last.safetensors`, `best.safetensors`, `metrics.csv`); the training
//! side (`state/`, metrics rows, burn modules) is `p2net-models`'. Every
//! file is written via a temporary file and a rename.

use std::fmt::Debug;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};
pub use crate::shape::NetShape;

pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.csv";
pub const LAST_WEIGHTS: &str = "last.safetensors";
pub const BEST_WEIGHTS: &str = "best.safetensors";
/// `points_per_s` counts training points through the network per second of
/// training steps (validation excluded); `matmul_fraction` is the share of
/// the matmul rate measured at the start of the same run that the training
/// steps' multiply-adds reached (empty where a network does not count them).
pub const METRICS_HEADER: &str = "epoch,loss,lr,val_miou,seconds,points_per_s,matmul_fraction";
/// The columns of runs written before `points_per_s` and `matmul_fraction`.
pub const OLD_METRICS_COLUMNS: usize = 5;

/// Training settings shared by every network (the paper's Table II:
/// P²Net 75,000 points, lr 0.01, 43 epochs; PointNet 50,000 points, lr
/// 0.01; PointNet++ 45,000 points, lr 0.003; 47 epochs; decay 0.9 per epoch).
/// Adam uses burn's defaults (beta1 0.9, beta2 0.999, epsilon 1e-5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    pub epochs: usize,
    /// Points sampled per frame and step (all of a frame if it has fewer);
    /// for a base segmenter also the number of points it takes at inference.
    pub points: usize,
    pub lr: f64,
    pub lr_decay: f64,
    pub seed: u64,
    /// Validate on every `val_stride`-th frame of the validation sequences.
    #[serde(default = "one")]
    pub val_stride: usize,
    /// Frames built ahead of the network by the producer thread.
    #[serde(default = "two")]
    pub prefetch: usize,
    /// Frames whose sampled points form one step's batch (1 = the paper).
    #[serde(default = "one")]
    pub frames_per_step: usize,
    /// P²Net: the loss weight of every train id (`None`: unweighted, the
    /// paper); see [`inverse_sqrt_weights`]. Absent from the config.json
    /// of unweighted runs, so theirs stay as they were.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class_weights: Option<Vec<f32>>,
    /// P²Net: how the training scores are perturbed
    /// ([`crate::ScoreAugment`]); absent (none) in the config.json of runs
    /// without augmentation.
    #[serde(default, skip_serializing_if = "crate::ScoreAugment::is_none")]
    pub augment: crate::ScoreAugment,
}

/// Loss weights from the number of training points of each train id
/// (`counts[0]`, the ignored class, is not used): `1 / sqrt(share)` for the
/// classes present, scaled so that the mean weight over the training
/// points is 1 (the loss keeps its scale, and so the learning rate its
/// meaning); 1 for absent classes (no point carries them). A class with a
/// hundredth of another's points counts ten times as much per point.
pub fn inverse_sqrt_weights(counts: &[u64]) -> Vec<f32> {
    let total: u64 = counts.iter().skip(1).sum();
    let raw: Vec<f64> = counts
        .iter()
        .enumerate()
        .map(|(c, &n)| {
            if c == 0 || n == 0 || total == 0 {
                0.0
            } else {
                (total as f64 / n as f64).sqrt()
            }
        })
        .collect();
    let mean: f64 = counts
        .iter()
        .zip(&raw)
        .map(|(&n, &w)| n as f64 * w)
        .sum::<f64>()
        / total.max(1) as f64;
    raw.iter()
        .map(|&w| if w > 0.0 { (w / mean) as f32 } else { 1.0 })
        .collect()
}

fn one() -> usize {
    1
}
fn two() -> usize {
    2
}

impl Default for TrainSettings {
    /// P²Net's settings in the paper.
    fn default() -> TrainSettings {
        TrainSettings {
            epochs: 43,
            points: 75_000,
            lr: 0.01,
            lr_decay: 0.9,
            seed: 0,
            val_stride: 1,
            prefetch: 2,
            frames_per_step: 1,
            class_weights: None,
            augment: crate::ScoreAugment::NONE,
        }
    }
}

impl TrainSettings {
    /// The paper's settings for `"p2net"`, `"pointnet"` or `"pointnet2"`.
    pub fn paper(arch: &str) -> TrainSettings {
        let (epochs, points, lr) = match arch {
            "pointnet2" => (47, 45_000, 0.003),
            "pointnet" => (47, 50_000, 0.01),
            _ => (43, 75_000, 0.01),
        };
        TrainSettings {
            epochs,
            points,
            lr,
            ..TrainSettings::default()
        }
    }

    /// `lr * lr_decay ^ epoch` (epochs counted from 0).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        self.lr * self.lr_decay.powi(epoch as i32)
    }

    /// Steps of one epoch of `frames` frames.
    pub fn steps_per_epoch(&self, frames: usize) -> usize {
        frames.div_ceil(self.frames_per_step.max(1))
    }
}

/// Everything that defines a run; written to `RUN/config.json`. `N` is the
/// network's shape ([`crate::NetConfig`] for P²Net,
/// `p2net_models::segmenters::ArchConfig` for the base segmenters).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound = "N: NetShape")]
pub struct RunConfig<N = crate::NetConfig> {
    pub p2net_version: String,
    pub net: N,
    pub train: TrainSettings,
    /// `LabelConfig::fingerprint()` of the label configuration trained under.
    pub label_config_fingerprint: String,
    pub train_sequences: Vec<String>,
    pub val_sequences: Vec<String>,
    /// The caller's own settings (dataset and score paths, device, ...),
    /// recorded but not compared on resume. (Base-segmenter runs written
    /// before the engine had a top-level `dataset` instead: read and ignored.)
    #[serde(default)]
    pub extra: serde_json::Value,
}

impl<N: NetShape> RunConfig<N> {
    /// Refuses a run made for another number of classes or another label
    /// configuration.
    pub fn check_compatible(&self, path: &Path, q: usize, fingerprint: &str) -> Result<()> {
        if self.net.q() != q {
            return Err(ModelError::Mismatch {
                path: path.to_path_buf(),
                what: "q (number of classes)".into(),
                expected: q.to_string(),
                found: self.net.q().to_string(),
            });
        }
        if self.label_config_fingerprint != fingerprint {
            return Err(ModelError::Mismatch {
                path: path.to_path_buf(),
                what: "label-config fingerprint".into(),
                expected: fingerprint.to_string(),
                found: self.label_config_fingerprint.clone(),
            });
        }
        Ok(())
    }

    /// What a resumed run must share with the one on disk: everything but
    /// the number of epochs (which may grow), the prefetch depth, the
    /// validation stride (neither changes a training step) and `extra`.
    pub fn check_resumable(&self, path: &Path, wanted: &RunConfig<N>) -> Result<()> {
        self.check_compatible(path, wanted.net.q(), &wanted.label_config_fingerprint)?;
        let mismatch = |what: &str, expected: String, found: String| ModelError::Mismatch {
            path: path.to_path_buf(),
            what: what.into(),
            expected,
            found,
        };
        if self.net != wanted.net {
            return Err(mismatch(
                "network",
                format!("{:?}", wanted.net),
                format!("{:?}", self.net),
            ));
        }
        let training_part = |t: &TrainSettings| TrainSettings {
            epochs: 0,
            prefetch: 0,
            val_stride: 0,
            ..t.clone()
        };
        let (a, b) = (training_part(&self.train), training_part(&wanted.train));
        if a != b {
            return Err(mismatch(
                "training settings",
                format!("{b:?}"),
                format!("{a:?}"),
            ));
        }
        if self.train_sequences != wanted.train_sequences {
            return Err(mismatch(
                "training sequences",
                wanted.train_sequences.join(","),
                self.train_sequences.join(","),
            ));
        }
        if self.val_sequences != wanted.val_sequences {
            return Err(mismatch(
                "validation sequences",
                wanted.val_sequences.join(","),
                self.val_sequences.join(","),
            ));
        }
        Ok(())
    }
}

/// Which weights of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Which {
    /// The epoch with the best validation mIoU (`best.safetensors`).
    Best,
    /// The last finished epoch (`last.safetensors`).
    Last,
}

impl Which {
    pub fn file_name(self) -> &'static str {
        match self {
            Which::Best => BEST_WEIGHTS,
            Which::Last => LAST_WEIGHTS,
        }
    }

    /// `best` or `last`, as the command line and Python name it.
    pub fn name(self) -> &'static str {
        match self {
            Which::Best => "best",
            Which::Last => "last",
        }
    }
}

impl std::str::FromStr for Which {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Which, String> {
        [Which::Best, Which::Last]
            .into_iter()
            .find(|w| w.name() == s)
            .ok_or_else(|| format!("{s:?} is neither \"best\" nor \"last\""))
    }
}

pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = p2net_kitti::read_text_file(path)?;
    serde_json::from_str(&text).map_err(|e| ModelError::bad_format(path, format!("bad JSON: {e}")))
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| ModelError::write(path, format!("cannot serialise: {e}")))?;
    text.push('\n');
    p2net_kitti::atomic_write_bytes(path, text.as_bytes())?;
    Ok(())
}

/// `RUN/config.json` of a run of networks of shape `N`.
pub fn load_config<N: NetShape>(run_dir: &Path) -> Result<RunConfig<N>> {
    let path = run_dir.join(CONFIG_FILE);
    if !path.is_file() {
        return Err(ModelError::not_found(
            &path,
            format!("not found: is this a `p2net {}` run directory?", N::COMMAND),
        ));
    }
    read_json(&path)
}
