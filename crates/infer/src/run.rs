//! P²Net run directories for inference: `config.json` and the weights,
//! read without burn. A weights file is the safetensors burn writes
//! (`layers.{i}.weight` `[in, out]`, `layers.{i}.bias`, `norms.{i}.gamma`,
//! `.beta`, `.running_mean`, `.running_var`, float32); every tensor's name,
//! dtype and shape is checked against the run's network before use, and
//! the BatchNorms are folded here ([`fold_layers`]) as the training side
//! folds them.

use std::path::Path;

use p2net_kitti::SafetensorsHeader;

use crate::config::NetConfig;
use crate::error::{ModelError, Result};
use crate::folded::{BATCH_NORM_EPSILON, FoldedNet, TrainedLayer, TrainedNorm, fold_layers};
use crate::rundir::{self, CONFIG_FILE, RunConfig, Which};

/// `RUN/config.json` of a `p2net train` run.
pub fn load_run_config(run_dir: &Path) -> Result<RunConfig> {
    rundir::load_config::<NetConfig>(run_dir)
}

/// One float32 tensor of `shape` named `name`.
fn tensor(
    path: &Path,
    bytes: &[u8],
    header: &SafetensorsHeader,
    name: &str,
    shape: &[usize],
) -> Result<Vec<f32>> {
    let info = header.tensors.get(name).ok_or_else(|| {
        ModelError::bad_format(path, format!("no tensor {name:?}: not this run's network"))
    })?;
    let want: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    if info.dtype != "F32" || info.shape != want {
        return Err(ModelError::bad_format(
            path,
            format!(
                "tensor {name:?} is {} {:?}, the run's network needs F32 {want:?}",
                info.dtype, info.shape
            ),
        ));
    }
    let start = header.data_start + info.begin as usize;
    let end = header.data_start + info.end as usize;
    Ok(bytes[start..end]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
        .collect())
}

/// The network of shape `config` with the weights of a safetensors file,
/// folded.
pub fn load_folded(config: &NetConfig, path: &Path) -> Result<FoldedNet> {
    if !path.is_file() {
        return Err(ModelError::not_found(path, "weights not found"));
    }
    config.validate()?;
    let bytes = p2net_kitti::read_file(path)?;
    let header = p2net_kitti::parse_safetensors_header(path, &bytes)?;
    let widths = config.widths();
    let n_layers = widths.len() - 1;
    let expected = 2 * n_layers + 4 * (n_layers - 1);
    if header.tensors.len() != expected {
        return Err(ModelError::bad_format(
            path,
            format!(
                "{} tensors, the run's network ({:?}) has {expected}",
                header.tensors.len(),
                widths
            ),
        ));
    }
    let mut layers = Vec::with_capacity(n_layers);
    for i in 0..n_layers {
        let (d_in, d_out) = (widths[i], widths[i + 1]);
        let get = |name: String, shape: &[usize]| tensor(path, &bytes, &header, &name, shape);
        let norm = if i + 1 < n_layers {
            Some(TrainedNorm {
                gamma: get(format!("norms.{i}.gamma"), &[d_out])?,
                beta: get(format!("norms.{i}.beta"), &[d_out])?,
                running_mean: get(format!("norms.{i}.running_mean"), &[d_out])?,
                running_var: get(format!("norms.{i}.running_var"), &[d_out])?,
                epsilon: BATCH_NORM_EPSILON,
            })
        } else {
            None
        };
        layers.push(TrainedLayer {
            d_in,
            d_out,
            weight: get(format!("layers.{i}.weight"), &[d_in, d_out])?,
            bias: get(format!("layers.{i}.bias"), &[d_out])?,
            norm,
        });
    }
    Ok(FoldedNet::new(fold_layers(layers)).with_head(config.score_head()))
}

/// Loads a trained run for inference: checks `q` and the label-config
/// fingerprint against the caller's before touching the weights, then
/// returns the run's config and the folded network.
pub fn load_model(
    run_dir: &Path,
    which: Which,
    q: usize,
    fingerprint: &str,
) -> Result<(RunConfig, FoldedNet)> {
    let config = load_run_config(run_dir)?;
    config.check_compatible(&run_dir.join(CONFIG_FILE), q, fingerprint)?;
    let folded = load_folded(&config.net, &run_dir.join(which.file_name()))?;
    Ok((config, folded))
}
