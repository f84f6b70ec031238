//! `p2net`: the command-line tool. Argument parsing and glue only; the work
//! is done in the library crates.

mod ablate;
mod args;
mod bench;
mod calibrate;
mod common;
mod demo;
mod eval;
mod export;
mod features;
mod info;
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
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Info(a) => info::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Features(a) => features::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Train(a) => train::run(a),
        Command::Refine(a) => refine::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::TrainBase(a) => train_base::run(a),
        Command::Predict(a) => predict::run(a),
        Command::Render(a) => render::run(a),
        Command::Export(a) => export::run(a),
        Command::Subset(a) => subset::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Ablate(a) => ablate::run(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
