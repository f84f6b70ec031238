//! `p2net train-base`: train a PointNet or PointNet++ base segmenter on
//! labelled sequences, with the official validation mIoU after every epoch.

use crate::args;
use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::Dataset;
use p2net_models::device_from_name;
use p2net_models::segmenters::{
    ArchConfig, PointNet2Config, PointNetConfig, TrainOptions, TrainSettings, train,
};

use crate::common::{ConfigArg, TrainProgress, epoch_reports_json};

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arch {
    /// PointNet segmentation network (global feature)
    Pointnet,
    /// PointNet++ SSG segmentation network
    Pointnet2,
}

#[derive(clap::Args)]
pub struct Args {
    /// Network
    #[arg(long, value_enum)]
    pub arch: Arch,
    /// Dataset root in SemanticKITTI layout (with labels/)
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Training sequences
    #[arg(long, value_name = "LIST", default_value = "00-03,06,07,09,10")]
    pub train: String,
    /// Validation sequences (official mIoU after every epoch; "" for none)
    #[arg(long, value_name = "LIST", default_value = "08")]
    pub val: String,
    /// Run directory: config.json, metrics.csv, last/best.safetensors, state/
    #[arg(long, value_name = "RUN")]
    pub out: PathBuf,
    /// Points per frame and step, and at inference [default: 50000 PointNet, 45000 PointNet++]
    #[arg(long, value_name = "N", value_parser = args::count)]
    pub points: Option<usize>,
    #[arg(long, value_name = "N", default_value_t = 47, value_parser = args::count)]
    pub epochs: usize,
    /// Initial learning rate (Adam) [default: 0.01 PointNet, 0.003 PointNet++]
    #[arg(long, value_name = "LR", value_parser = args::learning_rate)]
    pub lr: Option<f64>,
    /// Learning rate multiplier per epoch: lr * lr_decay^epoch
    #[arg(long, value_name = "F", default_value_t = 0.9, value_parser = args::fraction)]
    pub lr_decay: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Multiplier of every hidden width (1 = the original networks; e.g. 0.25 for CPU budgets)
    #[arg(long, value_name = "F", default_value_t = 1.0, value_parser = args::multiplier)]
    pub width: f64,
    /// PointNet++: number of set-abstraction levels (1..4, the finest kept)
    #[arg(long, value_name = "L", default_value_t = 4, value_parser = args::int_in(1, 4))]
    pub levels: usize,
    /// PointNet++: multiplier of the centroid counts (4096, 1024, 256, 64)
    #[arg(long, value_name = "F", default_value_t = 1.0, value_parser = args::multiplier)]
    pub npoint_scale: f64,
    /// Validate on every N-th frame of the validation sequences
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = args::count)]
    pub val_stride: usize,
    /// cpu (burn flex), cuda (needs a build with --features cuda) or gpu (burn wgpu: --features gpu)
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Continue the interrupted run in --out from its last finished epoch
    #[arg(long)]
    pub resume: bool,
    /// Training frames prepared ahead of the network
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = args::int_in(1, 64))]
    pub prefetch: usize,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print a JSON summary at the end
    #[arg(long)]
    pub json: bool,
}

/// The network the flags describe.
pub fn arch_config(args: &Args, q: usize) -> ArchConfig {
    match args.arch {
        Arch::Pointnet => ArchConfig::PointNet(PointNetConfig::paper(q).scaled(args.width)),
        Arch::Pointnet2 => ArchConfig::PointNet2(
            PointNet2Config::paper(q)
                .with_levels(args.levels)
                .scaled(args.width)
                .with_npoint_scale(args.npoint_scale),
        ),
    }
}

pub fn run(args: Args) -> Result<()> {
    let labels = args.config.load()?;
    let q = labels.num_classes();
    Dataset::open(&args.dataset).context("--dataset")?;
    let train_ids = p2net_kitti::parse_sequence_list(&args.train)?;
    let val_ids = if args.val.trim().is_empty() {
        Vec::new()
    } else {
        p2net_kitti::parse_sequence_list(&args.val)?
    };
    let device = device_from_name(&args.device)?;
    let arch = arch_config(&args, q);
    let mut settings = TrainSettings::paper(arch.name());
    settings.epochs = args.epochs;
    if let Some(p) = args.points {
        settings.points = p;
    }
    if let Some(lr) = args.lr {
        settings.lr = lr;
    }
    settings.lr_decay = args.lr_decay;
    settings.seed = args.seed;
    settings.val_stride = args.val_stride.max(1);
    settings.prefetch = args.prefetch;
    let opts = TrainOptions {
        dataset: args.dataset.clone(),
        labels,
        arch,
        settings,
        train_sequences: train_ids.clone(),
        val_sequences: val_ids,
        run_dir: args.out.clone(),
        resume: args.resume,
    };

    let mut progress = TrainProgress::new(args.epochs);
    let summary = train(&opts, &device, &mut |ev| progress.event(ev))?;
    progress.finish();
    let (val_frames, summary) = (summary.val_frames, summary.run);
    if args.json {
        let reports = epoch_reports_json(&summary.reports);
        let v = serde_json::json!({
            "arch": opts.arch.name(),
            "out": args.out.display().to_string(),
            "start_epoch": summary.start_epoch,
            "epochs": args.epochs,
            "train_frames": summary.train_frames,
            "val_frames": val_frames,
            "best_epoch": summary.best_epoch,
            "best_val_miou": summary.best_miou,
            "reports": reports,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "trained {} {} epochs (from epoch {}) on {} frames of {} -> {}",
            opts.arch.name(),
            summary.reports.len(),
            summary.start_epoch,
            summary.train_frames,
            train_ids.join(","),
            args.out.display()
        );
        if let (Some(e), Some(m)) = (summary.best_epoch, summary.best_miou) {
            println!("  best validation mIoU {:.2} % at epoch {e}", 100.0 * m);
        }
    }
    Ok(())
}
