//! The training side of a run directory: `state/` for resume
//! (`model.E.bpk`, `optim.E.bpk` after E epochs, `progress.json`),
//! `metrics.csv`, and burn modules to and from safetensors; the
//! configuration and weight-file names are [`p2net_infer::rundir`]'s
//! (re-exported here). Every file is written via a temporary file and a
//! rename.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{ModuleOptimizer, OptimizerRecord};
use burn::store::{ModuleRecord, ModuleSnapshot, SafetensorsStore};
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};

pub use p2net_infer::rundir::*;

use crate::{ModelError, Result};

pub(crate) const STATE_DIR: &str = "state";
pub(crate) const STATE_MODEL: &str = "model.bpk";
pub(crate) const STATE_OPTIM: &str = "optim.bpk";
pub(crate) const STATE_PROGRESS: &str = "progress.json";

/// Progress of a run, the commit point of an epoch (written last).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Progress {
    /// Epochs finished (the next epoch to run).
    pub epochs_done: usize,
    pub best_epoch: Option<usize>,
    pub best_miou: Option<f64>,
    /// Validation mIoU of the untrained network where that is a baseline
    /// to beat ([`NetShape::initial_is_baseline`]); absent before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_miou: Option<f64>,
}

pub(crate) fn state_path(run_dir: &Path, name: &str) -> PathBuf {
    run_dir.join(STATE_DIR).join(name)
}

/// The rows of `metrics.csv` of the epochs below `keep_below` (the rows of
/// an epoch that did not finish are dropped); rows of runs written before
/// the speed columns get them empty.
pub(crate) fn read_metrics_rows(path: &Path, keep_below: usize) -> Result<Vec<String>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| ModelError::io(path, e))?;
    let mut rows = Vec::new();
    let columns = METRICS_HEADER.split(',').count();
    for (i, line) in text.lines().enumerate() {
        if i == 0 || line.trim().is_empty() {
            continue;
        }
        let fields = line.split(',').count();
        let epoch: Option<usize> = line.split(',').next().and_then(|f| f.trim().parse().ok());
        let epoch = match epoch {
            Some(e) if fields == columns || fields == OLD_METRICS_COLUMNS => e,
            _ => {
                return Err(ModelError::bad_format(
                    path,
                    format!("line {}: bad row {line:?}", i + 1),
                ));
            }
        };
        if epoch < keep_below {
            let pad = ",".repeat(columns - fields);
            rows.push(format!("{line}{pad}"));
        }
    }
    Ok(rows)
}

pub(crate) fn write_metrics(path: &Path, rows: &[String]) -> Result<()> {
    let mut text = String::from(METRICS_HEADER);
    text.push('\n');
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    p2net_kitti::atomic_write_bytes(path, text.as_bytes())?;
    Ok(())
}

pub(crate) fn save_optim(optim: &ModuleOptimizer, path: &Path) -> Result<()> {
    let bytes = optim
        .to_record()
        .into_bytes()
        .map_err(|e| ModelError::write(path, format!("cannot serialise optimizer: {e:?}")))?;
    p2net_kitti::atomic_write_bytes(path, &bytes)?;
    Ok(())
}

pub(crate) fn load_optim(optim: ModuleOptimizer, path: &Path) -> Result<ModuleOptimizer> {
    let bytes = std::fs::read(path).map_err(|e| ModelError::io(path, e))?;
    let record = OptimizerRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| ModelError::bad_format(path, format!("bad optimizer state: {e:?}")))?;
    Ok(optim.load_record(record))
}

/// A module's weights as safetensors bytes.
pub(crate) fn module_to_safetensors<M: Module>(m: &M) -> std::result::Result<Vec<u8>, String> {
    let mut store = SafetensorsStore::from_bytes(None);
    m.save_into(&mut store).map_err(|e| e.to_string())?;
    store.get_bytes().map_err(|e| e.to_string())
}

/// Fills `m` with the weights of safetensors bytes; every parameter must
/// be there and fit.
pub(crate) fn module_from_safetensors<M: Module>(
    m: &mut M,
    bytes: Vec<u8>,
) -> std::result::Result<(), String> {
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let result = m.load_from(&mut store).map_err(|e| e.to_string())?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(format!(
            "weights do not fit the network: errors {:?}, missing {:?}",
            result.errors, result.missing
        ));
    }
    Ok(())
}

/// The full training state of a module (burnpack, keeps burn's parameter
/// ids so that the optimizer state matches on resume).
pub(crate) fn module_state_bytes<M: Module>(m: &M) -> std::result::Result<Vec<u8>, String> {
    m.clone()
        .into_record()
        .into_bytes()
        .map(|b| b.to_vec())
        .map_err(|e| format!("{e:?}"))
}

pub(crate) fn module_load_state<M: Module>(m: M, bytes: Vec<u8>) -> std::result::Result<M, String> {
    let record =
        ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| format!("{e:?}"))?;
    m.try_load_record(record).map_err(|e| format!("{e:?}"))
}

#[cfg(test)]
mod weight_tests {
    /// Weights against their definition: ratios are square roots of the
    /// count ratios, the mean over the training points is 1, the ignored
    /// and absent classes get 1.
    #[test]
    fn inverse_sqrt_weights_by_definition() {
        let counts = [5u64, 100, 25, 0, 1];
        let w = super::inverse_sqrt_weights(&counts);
        assert_eq!(w.len(), 5);
        assert_eq!((w[0], w[3]), (1.0, 1.0));
        assert!((w[4] / w[1] - 10.0).abs() < 1e-5, "{w:?}");
        assert!((w[2] / w[1] - 2.0).abs() < 1e-5, "{w:?}");
        let mean: f64 = [1, 2, 4]
            .iter()
            .map(|&c| counts[c] as f64 * w[c] as f64)
            .sum::<f64>()
            / 126.0;
        assert!((mean - 1.0).abs() < 1e-6, "{mean}");
        // No labelled point at all: every weight 1.
        assert_eq!(super::inverse_sqrt_weights(&[3, 0, 0]), vec![1.0; 3]);
    }
}
