//! P²Net run directories (the engine's [`crate::engine::rundir`] with
//! P²Net's shape): loading a trained run for inference.

use std::path::Path;

use burn::tensor::Device;

use crate::engine::rundir::{self, CONFIG_FILE};
// The run-directory items the inference code names through this module.
pub use crate::engine::rundir::{RunConfig, Which};
use crate::error::{ModelError, Result};
use crate::infer::FoldedNet;
use crate::net::{NetConfig, P2Net};

/// `RUN/config.json` of a `p2net train` run.
pub fn load_run_config(run_dir: &Path) -> Result<RunConfig> {
    rundir::load_config::<NetConfig>(run_dir)
}

/// A network of shape `config` with the weights of a safetensors file.
pub(crate) fn load_safetensors(config: &NetConfig, path: &Path, device: &Device) -> Result<P2Net> {
    if !path.is_file() {
        return Err(ModelError::file(path, "weights not found"));
    }
    let bytes = p2net_kitti::read_file(path)?;
    p2net_kitti::parse_safetensors_header(path, &bytes)?;
    let mut model = P2Net::new(config, device, 0)?;
    rundir::module_from_safetensors(&mut model, bytes)
        .map_err(|e| ModelError::file(path, format!("{e} ({config:?})")))?;
    Ok(model)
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
    let folded = model.fold(&config.net, &plain);
    Ok((config, folded))
}
