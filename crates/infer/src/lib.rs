//! p2net-infer: P²Net inference without burn. What refining a frame needs
//! once a network is trained, and nothing of training:
//!
//! - [`NetConfig`] / [`Head`]: the network's shape as `config.json`
//!   records it; [`RunConfig`] the whole run's (`rundir`).
//! - [`FoldedNet`]: the eval form, BatchNorm folded into the preceding
//!   Linear ([`fold_layers`]); takes a plain row-major `n x F` `&[f32]`,
//!   gives softmax probabilities (`n x q`). Row blocks of 256 spread over
//!   the rayon threads, each taken through all layers while it stays in L2,
//!   one single-threaded gemm per layer into a buffer pre-filled with the
//!   bias, ReLU in place. [`ScoreHead`] turns the last layer's output into
//!   logits.
//! - [`QuantNet`]: the int8 and bf16 forms and their kernels (AMX, AVX-512
//!   VNNI, AVX2, portable), chosen by the CPU tier of `p2net-cpu`.
//! - [`InferenceNet`] / [`load_inference`]: a run loaded at a precision and
//!   a skip setting ([`InferenceOptions`]), with its `calibration.json`
//!   ([`Calibration`]: int8 ranges, the [`SkipRule`]).
//! - [`load_model`]: a trained run directory as a [`FoldedNet`], its
//!   safetensors read and checked here ([`load_folded`]), with the
//!   label-config / q checks.
//!
//! Training (burn, the engine, PointNet and PointNet++) is `p2net-models`,
//! which depends on this crate and re-exports it.

// unsafe: the SIMD and AMX kernels (quant/, amx.rs) and the gemm calls of the fp32 host path; every block has its SAFETY comment.
#![allow(unsafe_code)]

mod amx;
mod augment;
mod config;
mod error;
mod fast;
mod folded;
mod head;
mod ln;
mod quant;
mod run;
pub mod rundir;
mod shape;
mod skip;

pub use augment::ScoreAugment;
pub use config::{Head, NetConfig};
pub use error::{ModelError, Result};
pub use fast::{
    CALIBRATION_FILE, Calibration, InferenceNet, InferenceOptions, Precision, Refinement,
    SkipChoice, SkipMode, SkipTrial, file_checksum, load_inference,
};
pub use folded::{
    BATCH_NORM_EPSILON, FoldedLayer, FoldedNet, OffloadedNet, TrainedLayer, TrainedNorm,
    fold_layers, is_host_device,
};
pub use head::{PRIOR_FLOOR, ScoreHead};
pub use p2net_kitti::{softmax_rows, softmax_rows_fast};
pub use quant::{
    ACTIVATION_MAX, ActivationRanges, Kernel, QuantNet, Reduced, bf16_to_f32, f32_to_bf16,
};
pub use run::{load_folded, load_model, load_run_config};
pub use rundir::{
    BEST_WEIGHTS, CONFIG_FILE, LAST_WEIGHTS, METRICS_FILE, NetShape, RunConfig, TrainSettings,
    Which, inverse_sqrt_weights,
};
pub use skip::{CONFIDENCE_GRID, DISTANCE_GRID, SkipRule, agreement};

/// The version of p2net (the workspace version), written into every run's
/// `config.json`.
pub const P2NET_VERSION: &str = env!("CARGO_PKG_VERSION");
