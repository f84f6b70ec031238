//! `p2net`: the command-line tool. Argument parsing and glue only; the work
//! is done in the library crates.

mod ablate;
mod args;
mod bag;
mod bench;
mod calibrate;
mod common;
mod demo;
mod distill;
mod eval;
mod export;
mod features;
mod info;
mod poses;
mod predict;
mod refine;
mod render;
mod simulate;
mod subset;
mod train;
mod train_base;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "p2net", version, about = "Temporally consistent LiDAR semantic segmentation (P²Net)", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Synthetic LiDAR sequences with ground truth, in SemanticKITTI layout
    Simulate(simulate::Args),
    /// What a dataset holds: sequences, frames, points, labels, poses
    Info(info::Args),
    /// Official SemanticKITTI metric (mIoU, per-class IoU, accuracy) of predictions
    Eval(eval::Args),
    /// Dump the P²Net input feature matrix of one frame as .npy
    Features(features::Args),
    /// Time per frame of every stage of the pipeline
    Bench(bench::Args),
    /// Train P²Net on the scores of training sequences
    Train(train::Args),
    /// Train a (small) P²Net on a teacher run's refined probabilities and the labels
    Distill(distill::Args),
    /// Refine the scores of sequences and write predictions
    Refine(refine::Args),
    /// Measure what fast inference needs (int8 ranges, the skip rule) on validation sequences
    Calibrate(calibrate::Args),
    /// Train a PointNet or PointNet++ base segmenter
    TrainBase(train_base::Args),
    /// Write per-point class scores of a trained base segmenter
    Predict(predict::Args),
    /// Bird's-eye PNG panels of predictions, refinement and ground truth
    Render(render::Args),
    /// Coloured binary PLY of a frame for any 3D viewer
    Export(export::Args),
    /// Every S-th scan, at most N per sequence, as a dataset of its own (links, not copies)
    Subset(subset::Args),
    /// The whole paper in miniature, on a simulated dataset or an existing one (--dataset)
    Demo(demo::Args),
    /// Train and score P²Net variants (previous frames, neighbours, spatial) beside the baselines: one table
    Ablate(ablate::Args),
    /// ROS 2 bags (MCAP): info, export to the SemanticKITTI layout, refine, import labels
    Bag(bag::Args),
    /// Estimate the poses of a dataset without them from its scans (LiDAR odometry, KISS-ICP's method)
    Odometry(poses::Args),
}

/// glibc gives freed blocks above its mmap threshold (128 KiB, adapting up
/// to 32 MiB) back to the kernel and page-faults them in again on the next
/// allocation, and burn allocates and frees tensors of megabytes at every
/// training step. Keeping freed memory in the heap made an epoch of the
/// demo's PointNet training 20 % faster (14.8-16.0 s -> 12.2-12.4 s, the
/// same losses); P²Net's training and inference did not change. Only the
/// commands that run burn's networks keep it: in `refine`, whose per-frame
/// buffers change size with every frame, a heap that never shrinks
/// fragmented and grew with the sequence (with 8 spatial neighbours, the
/// recommended refiner: peak RSS 24 -> 33 -> 44 MB over 30, 300 and 900
/// small simulated frames).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)] // the one FFI call of the binary
fn keep_freed_memory() {
    const M_TRIM_THRESHOLD: i32 = -1;
    const M_MMAP_THRESHOLD: i32 = -3;
    unsafe extern "C" {
        fn mallopt(param: i32, value: i32) -> i32;
    }
    // SAFETY: mallopt only sets allocator parameters; called before any
    // other thread exists. A refused value leaves glibc's default.
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 32 << 20);
        mallopt(M_TRIM_THRESHOLD, i32::MAX);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

fn main() {
    let cli = Cli::parse();
    if matches!(
        cli.command,
        Command::Train(_) | Command::Distill(_) | Command::TrainBase(_) | Command::Predict(_)
    ) {
        keep_freed_memory();
    }
    let result = match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Info(a) => info::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Features(a) => features::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Train(a) => train::run(a),
        Command::Distill(a) => distill::run(a),
        Command::Refine(a) => refine::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::TrainBase(a) => train_base::run(a),
        Command::Predict(a) => predict::run(a),
        Command::Render(a) => render::run(a),
        Command::Export(a) => export::run(a),
        Command::Subset(a) => subset::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Ablate(a) => ablate::run(a),
        Command::Bag(a) => bag::run(a),
        Command::Odometry(a) => poses::run(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
