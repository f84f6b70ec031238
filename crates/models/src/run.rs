//! Run directories: `config.json`, `metrics.csv`, weights, resume state.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::{ModuleRecord, ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Bytes, Device};
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};
use crate::infer::FoldedNet;
use crate::net::{NetConfig, P2Net};

pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.csv";
pub const LAST_WEIGHTS: &str = "last.safetensors";
pub const BEST_WEIGHTS: &str = "best.safetensors";
pub(crate) const STATE_DIR: &str = "state";
pub(crate) const STATE_MODEL: &str = "model.bpk";
pub(crate) const STATE_OPTIM: &str = "optim.bpk";
pub(crate) const STATE_PROGRESS: &str = "progress.json";
pub(crate) const METRICS_HEADER: &str = "epoch,loss,lr,val_miou,seconds";

/// The training settings (the paper's: 75,000 points, lr 0.01, decay 0.9 per
/// epoch, 43 epochs with PointNet scores). Adam uses burn's defaults
/// (beta1 0.9, beta2 0.999, epsilon 1e-5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    pub epochs: usize,
    /// Points sampled per frame and step (all of a frame if it has fewer).
    pub points: usize,
    pub lr: f64,
    pub lr_decay: f64,
    pub seed: u64,
    /// Frames built ahead of the network by the producer thread.
    pub prefetch: usize,
}

impl Default for TrainSettings {
    fn default() -> TrainSettings {
        TrainSettings {
            epochs: 43,
            points: 75_000,
            lr: 0.01,
            lr_decay: 0.9,
            seed: 0,
            prefetch: 2,
        }
    }
}

impl TrainSettings {
    /// `lr * lr_decay ^ epoch` (epochs counted from 0).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        self.lr * self.lr_decay.powi(epoch as i32)
    }
}

/// Everything that defines a run; written to `RUN/config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    pub p2net_version: String,
    pub net: NetConfig,
    pub train: TrainSettings,
    /// `LabelConfig::fingerprint()` of the label configuration trained under.
    pub label_config_fingerprint: String,
    pub train_sequences: Vec<String>,
    pub val_sequences: Vec<String>,
    /// The caller's own settings (dataset and score paths, device, ...),
    /// recorded but not compared on resume.
    #[serde(default)]
    pub extra: serde_json::Value,
}

impl RunConfig {
    /// Refuses a run made for another number of classes or another label
    /// configuration.
    pub fn check_compatible(&self, path: &Path, q: usize, fingerprint: &str) -> Result<()> {
        if self.net.q != q {
            return Err(ModelError::Mismatch {
                path: path.to_path_buf(),
                what: "q (number of classes)".into(),
                expected: q.to_string(),
                found: self.net.q.to_string(),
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
    /// the number of epochs (which may grow) and `extra`.
    pub(crate) fn check_resumable(&self, path: &Path, wanted: &RunConfig) -> Result<()> {
        self.check_compatible(path, wanted.net.q, &wanted.label_config_fingerprint)?;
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
        let (mut a, mut b) = (self.train.clone(), wanted.train.clone());
        a.epochs = 0;
        b.epochs = 0;
        a.prefetch = 0;
        b.prefetch = 0;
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
}

/// Progress of a run, the commit point of an epoch (written last).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Progress {
    /// Epochs finished (the next epoch to run).
    pub epochs_done: usize,
    pub best_epoch: Option<usize>,
    pub best_miou: Option<f64>,
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = p2net_kitti::read_text_file(path)?;
    serde_json::from_str(&text).map_err(|e| ModelError::file(path, format!("bad JSON: {e}")))
}

pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| ModelError::file(path, format!("cannot serialise: {e}")))?;
    text.push('\n');
    p2net_kitti::atomic_write_bytes(path, text.as_bytes())?;
    Ok(())
}

/// `RUN/config.json`.
pub fn load_run_config(run_dir: &Path) -> Result<RunConfig> {
    let path = run_dir.join(CONFIG_FILE);
    if !path.is_file() {
        return Err(ModelError::file(
            &path,
            "not found: is this a `p2net train` run directory?",
        ));
    }
    read_json(&path)
}

/// Weights as canonical safetensors (same weights, same bytes), written
/// atomically.
pub(crate) fn save_safetensors(model: &P2Net, path: &Path) -> Result<()> {
    let mut store = SafetensorsStore::from_bytes(None);
    model
        .save_into(&mut store)
        .map_err(|e| ModelError::file(path, format!("cannot serialise weights: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| ModelError::file(path, format!("cannot serialise weights: {e}")))?;
    let bytes = p2net_kitti::canonical_safetensors(path, &bytes)?;
    p2net_kitti::atomic_write_bytes(path, &bytes)?;
    Ok(())
}

/// A network of shape `config` with the weights of a safetensors file.
pub(crate) fn load_safetensors(config: &NetConfig, path: &Path, device: &Device) -> Result<P2Net> {
    if !path.is_file() {
        return Err(ModelError::file(path, "weights not found"));
    }
    let bytes = p2net_kitti::read_file(path)?;
    p2net_kitti::parse_safetensors_header(path, &bytes)?;
    let mut model = P2Net::new(config, device, 0)?;
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let result = model
        .load_from(&mut store)
        .map_err(|e| ModelError::file(path, format!("cannot load weights: {e}")))?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(ModelError::file(
            path,
            format!(
                "weights do not fit the network {config:?}: errors {:?}, missing {:?}",
                result.errors, result.missing
            ),
        ));
    }
    Ok(model)
}

/// The full training state of the model (burnpack, keeps parameter ids so
/// that the optimizer state matches on resume).
pub(crate) fn save_model_state(model: &P2Net, path: &Path) -> Result<()> {
    let bytes = model
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| ModelError::file(path, format!("cannot serialise model state: {e:?}")))?;
    p2net_kitti::atomic_write_bytes(path, &bytes)?;
    Ok(())
}

pub(crate) fn load_model_state(model: P2Net, path: &Path) -> Result<P2Net> {
    let bytes = std::fs::read(path).map_err(|e| ModelError::io(path, e))?;
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| ModelError::file(path, format!("bad model state: {e:?}")))?;
    model
        .try_load_record(record)
        .map_err(|e| ModelError::file(path, format!("model state does not fit: {e:?}")))
}

pub(crate) fn state_path(run_dir: &Path, name: &str) -> PathBuf {
    run_dir.join(STATE_DIR).join(name)
}

/// Loads a trained run for inference: checks `q` and the label-config
/// fingerprint against the caller's before touching the weights, then
/// returns the run's config and the folded network on `device`.
pub fn load_model(
    run_dir: &Path,
    which: Which,
    q: usize,
    fingerprint: &str,
    device: &Device,
) -> Result<(RunConfig, FoldedNet)> {
    let config = load_run_config(run_dir)?;
    config.check_compatible(&run_dir.join(CONFIG_FILE), q, fingerprint)?;
    let plain = device.clone().inner();
    let model = load_safetensors(&config.net, &run_dir.join(which.file_name()), &plain)?;
    Ok((config, model.fold(&plain)))
}
