//! p2net-segmenters: the base segmenters of the paper, PointNet and
//! PointNet++ (SSG), in burn 0.22: training, checkpoints and per-point class
//! scores for every point of every scan.
//!
//! - [`nets`]: the networks and their configurations
//!   ([`PointNetConfig::paper`], [`PointNet2Config::paper`], `scaled`,
//!   `with_levels` for CPU budgets).
//! - [`geom`]: exact, multi-threaded farthest point sampling, ball query,
//!   3-NN interpolation and nearest neighbours, each with a brute-force
//!   reference.
//! - [`train()`]: Adam, cross-entropy ignoring train id 0, one frame per
//!   step, `lr * decay^epoch`, validation mIoU per epoch, run directory
//!   (`config.json`, `metrics.csv`, `last`/`best.safetensors`, `state/`),
//!   resume.
//! - [`Segmenter`]: a trained run for inference; [`Segmenter::infer_frame`]
//!   gives `N x q` softmax scores for every point of a scan (network on a
//!   random subset, nearest subset point for the rest), with stage timing;
//!   [`predict_sequence`] writes score and prediction files.

mod error;
pub mod geom;
mod model;
pub mod nets;
mod predict;
mod train;

pub use error::{Result, SegError};
pub use model::{
    ArchConfig, BEST_WEIGHTS, CONFIG_FILE, LAST_WEIGHTS, METRICS_FILE, Net, Prepared, SegRunConfig,
    TrainSettings, Which, load_run_config,
};
pub use nets::{PointNet2Config, PointNetConfig, SaLevel};
pub use predict::{
    FrameTiming, PredictSummary, Segmenter, argmax_valid, frame_seed, predict_sequence,
    random_subset,
};
pub use train::{
    EpochReport, TrainEvent, TrainOptions, TrainSummary, load_trained, train, validate,
};

/// Re-exported so that callers can name devices without depending on burn.
pub use burn::tensor::Device;

/// The workspace version, written into every run's `config.json`.
pub const P2NET_VERSION: &str = env!("CARGO_PKG_VERSION");

/// `cpu` (burn flex) or `cuda` (GPU 0, with the `cuda` feature).
pub fn device_from_name(name: &str) -> Result<Device> {
    match name {
        "cpu" | "flex" => Ok(Device::flex()),
        "cuda" | "gpu" => cuda_device(),
        other => Err(SegError::Device(format!(
            "unknown device {other:?} (expected cpu or cuda)"
        ))),
    }
}

#[cfg(feature = "cuda")]
fn cuda_device() -> Result<Device> {
    Ok(Device::cuda(0))
}

#[cfg(not(feature = "cuda"))]
fn cuda_device() -> Result<Device> {
    Err(SegError::Device(
        "this p2net was built without CUDA; rebuild with `--features cuda`".into(),
    ))
}
