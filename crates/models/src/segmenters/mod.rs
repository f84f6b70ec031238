//! The base segmenters of the paper, PointNet and PointNet++ (SSG): their
//! networks, training on the [`crate::engine`], and per-point class scores
//! for every point of every scan.
//!
//! - [`nets`]: the networks and their configurations
//!   ([`PointNetConfig::paper`], [`PointNet2Config::paper`], `scaled`,
//!   `with_levels` for CPU budgets).
//! - [`geom`]: exact, multi-threaded farthest point sampling, ball query,
//!   3-NN interpolation and nearest neighbours, each with a brute-force
//!   reference.
//! - [`train()`]: a labelled dataset as the engine's source (one frame of
//!   `points` random points per step), validation mIoU per epoch with the
//!   official metric on every point of the validation frames.
//! - [`Segmenter`]: a trained run for inference; [`Segmenter::infer_frame`]
//!   gives `N x q` softmax scores for every point of a scan (network on a
//!   random subset, nearest subset point for the rest), with stage timing;
//!   [`predict_sequence`] writes score and prediction files.

mod arch;
pub mod geom;
pub mod nets;
mod predict;
mod train;

pub use crate::engine::random_subset;
pub use crate::engine::rundir::{
    BEST_WEIGHTS, CONFIG_FILE, LAST_WEIGHTS, METRICS_FILE, TrainSettings, Which,
};
pub use crate::{Device, EpochReport, TrainEvent, device_from_name};
pub use arch::{ArchConfig, Net, Prepared, SegRunConfig, load_run_config};
pub use nets::{PointNet2Config, PointNetConfig, SaLevel};
pub use predict::{
    FrameTiming, PredictSummary, Segmenter, argmax_valid, frame_seed, predict_sequence,
};
pub use train::{SegTrainSummary, TrainOptions, load_trained, train, validate};
