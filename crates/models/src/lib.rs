//! p2net-models: the P²Net network (burn 0.22), its folded inference form,
//! training with checkpoints, and run directories.
//!
//! - [`NetConfig`] / [`P2Net`]: the per-point MLP `(F, 128, 1024, 512, 256,
//!   128, q)`, BatchNorm + ReLU after every layer but the last,
//!   `F = K * (q + 5) + q + 1`.
//! - [`FoldedNet`]: the eval form, BatchNorm folded into the preceding
//!   Linear; takes a plain row-major `n x F` `&[f32]`, gives softmax
//!   probabilities (`n x q`) without autodiff. On the CPU (burn flex) it
//!   runs a fused host path: 256-row blocks spread over the rayon threads,
//!   each block taken through all layers while it stays in L2, one
//!   single-threaded gemm per layer into a buffer pre-filled with the bias,
//!   ReLU in place (the same gemm kernels burn flex uses, without its
//!   separate bias and ReLU passes over memory). On other devices (CUDA) it
//!   runs burn tensors in batches of [`FoldedNet::batch_rows`] points.
//! - [`engine`]: the one training engine of every network here (Adam,
//!   per-epoch learning-rate decay and validation, run directory, resume,
//!   producer thread, warm-up estimate, points/s and matmul fraction); a
//!   network plugs in through [`engine::Trainable`]. [`train()`] is P²Net on
//!   it: a frame is a feature matrix ([`TrainFrame`]) from a [`FrameSource`].
//! - [`segmenters`]: the base segmenters PointNet and PointNet++ (SSG), on
//!   the same engine and layers ([`layers`]: BatchNorm statistics as
//!   `ones x X` products).
//!
//! A run directory ([`engine::rundir`]) holds `config.json` ([`RunConfig`]),
//! `metrics.csv` (`epoch,loss,lr,val_miou,seconds,points_per_s,matmul_fraction`),
//! `last.safetensors`, `best.safetensors`, and `state/` for resume:
//! `model.E.bpk` (burnpack, keeps burn's parameter ids), `optim.E.bpk` (Adam
//! moments and step counts), E the epochs done, and `progress.json` (written last: the commit
//! point of an epoch). Runs written before the engine (five-column
//! `metrics.csv`, base-segmenter `config.json` with a top-level `dataset`)
//! still load and resume.
//! - [`load_model`]: a trained run directory back as a [`FoldedNet`], with the
//!   label-config / q checks.
//!
//! Devices: [`device_from_name`] (`cpu` = burn flex; `cuda` with this crate's
//! `cuda` feature).

mod amx;
mod augment;
pub mod engine;
mod error;
mod fast;
mod head;
mod infer;
pub mod layers;
mod mlp_step;
mod net;
mod quant;
mod run;
pub mod segmenters;
mod skip;
mod softmax;
mod train;

pub use augment::ScoreAugment;
pub use engine::rundir::{
    BEST_WEIGHTS, CONFIG_FILE, LAST_WEIGHTS, METRICS_FILE, NetShape, RunConfig, TrainSettings,
    Which, inverse_sqrt_weights,
};
pub use engine::{
    EpochReport, Estimate, PointSampler, SourceError, TrainEvent, TrainSource, TrainSummary,
};
pub use error::{ModelError, Result};
pub use fast::{
    CALIBRATION_FILE, Calibration, InferenceNet, InferenceOptions, Precision, Refinement,
    SkipChoice, SkipMode, SkipTrial, file_checksum, load_inference,
};
pub use head::{PRIOR_FLOOR, ScoreHead};
pub use infer::{FoldedLayer, FoldedNet, device_from_name, measure_matmul_gflops};
pub use net::{Head, NetConfig, P2Net};
pub use quant::{ActivationRanges, Kernel, QuantNet, Reduced, bf16_to_f32, f32_to_bf16};
pub use run::{load_model, load_run_config};
pub use skip::{CONFIDENCE_GRID, DISTANCE_GRID, SkipRule, agreement};
pub use train::{FrameSource, TrainFrame, train};

/// The version of this crate (the workspace version of p2net), written into
/// every run's `config.json`.
pub const P2NET_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Re-exported so that callers can name devices without depending on burn.
pub use burn::tensor::Device;
