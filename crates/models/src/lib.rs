//! p2net-models: the P²Net network in burn 0.22 and its training with
//! checkpoints, the base segmenters, on top of the burn-free inference
//! crate `p2net-infer` (re-exported: folded and quantised networks, run
//! configs, loading a run).
//!
//! - [`NetConfig`] / [`P2Net`]: the per-point MLP `(F, 128, 1024, 512, 256,
//!   128, q)`, BatchNorm + ReLU after every layer but the last,
//!   `F = K * (q + 5) + q + 1`.
//! - [`FoldedNet`] (from `p2net-infer`): the eval form; [`P2Net::fold`]
//!   makes it from a trained network on the host.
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
//! Devices (training): [`device_from_name`] (`cpu` = burn flex; `cuda`
//! with this crate's `cuda` feature). Inference runs on the host.

mod device;
pub mod engine;
mod frame;
pub mod kitti;
pub mod layers;
mod mlp_step;
mod net;
pub mod segmenters;
mod train;

pub use device::{DeviceNet, device_from_name, measure_matmul_gflops, wgpu_adapters};
pub use engine::{
    EpochReport, Estimate, PointSampler, SourceError, TrainEvent, TrainSource, TrainSummary,
};
pub use net::P2Net;
/// The burn-free inference side, re-exported (see [`p2net_infer`]).
pub use p2net_infer::*;
pub use train::{FrameSource, SoftTargets, TrainFrame, train};

/// Re-exported so that callers can name devices without depending on burn.
pub use burn::tensor::Device;
