//! `p2net train`: train P²Net on the scores of training sequences, with
//! the official validation mIoU after every epoch.

use crate::args;
use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::Dataset;
use p2net_models::kitti::{KittiFrames, KittiValidation};
use p2net_models::{
    FoldedNet, Head, NetConfig, RunConfig, ScoreAugment, SourceError, TrainSettings, TrainSource,
    device_from_name, train,
};
use p2net_temporal::FeatureLayout;

use crate::common::{ConfigArg, LayoutArgs, TrainProgress, epoch_reports_json};

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in SemanticKITTI layout (with labels/ for the sequences used)
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    #[command(flatten)]
    pub poses: crate::poses::PosesArg,
    /// Scores root: SCORES/sequences/XX/scores/NNNNNN.npy (the segmenter's probabilities)
    #[arg(long, value_name = "DIR")]
    pub scores: PathBuf,
    /// Training sequences
    #[arg(long, value_name = "LIST", default_value = "00-03,06,07,09,10")]
    pub train: String,
    /// Validation sequences (official mIoU after every epoch; "" for none)
    #[arg(long, value_name = "LIST", default_value = "08")]
    pub val: String,
    /// Run directory: config.json, metrics.csv, last/best.safetensors, state/
    #[arg(long, value_name = "RUN")]
    pub out: PathBuf,
    /// The feature: previous frames, neighbours in each, spatial neighbours
    #[command(flatten)]
    pub layout: LayoutArgs,
    /// Points sampled per frame and step (all if a frame has fewer)
    #[arg(long, value_name = "N", default_value_t = 75_000, value_parser = args::count)]
    pub points: usize,
    #[arg(long, value_name = "N", default_value_t = 43, value_parser = args::count)]
    pub epochs: usize,
    /// Initial learning rate (Adam)
    #[arg(long, value_name = "LR", default_value_t = 0.01, value_parser = args::learning_rate)]
    pub lr: f64,
    /// Learning rate multiplier per epoch: lr * lr_decay^epoch
    #[arg(long, value_name = "F", default_value_t = 0.9, value_parser = args::fraction)]
    pub lr_decay: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Hidden layer widths (the paper's: 128,1024,512,256,128; the
    /// default was chosen by measurement, docs/realtime.md)
    #[arg(
        long,
        value_name = "LIST",
        default_value = "32",
        value_delimiter = ',',
        value_parser = args::layer_width
    )]
    pub hidden: Vec<usize>,
    /// The paper's network: --head direct --hidden 128,1024,512,256,128
    /// --spatial 0 --neighbours 1 (the defaults are the recommended
    /// refiner: the pool head, one hidden layer of 32, 4 spatial neighbours)
    #[arg(long, conflicts_with_all = ["head", "hidden", "spatial", "neighbours"])]
    pub paper: bool,
    /// cpu (burn flex), cuda (needs a build with --features cuda) or gpu (burn wgpu: --features gpu)
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Continue the interrupted run in --out from its last finished epoch
    #[arg(long)]
    pub resume: bool,
    /// Validate on every S-th frame of the validation sequences (all frames
    /// still pass through the nearest-neighbour stream); 1 = every frame
    #[arg(long, value_name = "S", default_value_t = 1, value_parser = args::count)]
    pub val_stride: usize,
    /// Training frames built ahead of the network
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = args::int_in(1, 64))]
    pub prefetch: usize,
    /// Frames whose sampled points form one step's batch (1 = the paper);
    /// more frames per step make larger matrix products, fewer steps
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = args::int_in(1, 64))]
    pub frames_per_step: usize,
    /// Loss weight per class: none (the paper) or inverse-sqrt (1 /
    /// sqrt(share of the training points), mean 1 over them), so that rare
    /// classes are not learned away; recorded in config.json
    #[arg(long, value_enum, default_value_t = ClassWeights::None)]
    pub class_weights: ClassWeights,
    /// The output: pool (the network weighs the log-scores of the point
    /// and of each neighbour, starting from the point's own: it cannot
    /// learn the training sequences' class frequencies), pool-residual
    /// (the pool plus a per-class correction, weighted 0, 0.5 or 1 by
    /// what does best on the validation sequences), residual (it corrects
    /// the point's own log-probabilities, starting from no correction) or
    /// direct (the paper: its output is the logits). auto: pool-residual
    /// with validation sequences, pool without (nothing would show that a
    /// correction carries over)
    #[arg(long, value_enum, default_value_t = HeadArg::Auto)]
    pub head: HeadArg,
    #[command(flatten)]
    pub augment: AugmentArgs,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print a JSON summary at the end
    #[arg(long)]
    pub json: bool,
}

/// Spatial neighbours of `p2net train` without `--spatial`: the
/// recommended refiner's (docs/strong-segmenters.md; 4 rather than 8 by
/// the measurements in docs/realtime.md: as accurate, a fifth faster).
pub const RECOMMENDED_SPATIAL: usize = 4;

/// `--head`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum HeadArg {
    Auto,
    PoolResidual,
    Pool,
    Residual,
    Direct,
}

impl HeadArg {
    /// The head, given whether the run has validation sequences.
    pub fn head(self, validated: bool) -> Head {
        match self {
            HeadArg::Auto if validated => Head::PoolResidual,
            HeadArg::Auto => Head::Pool,
            HeadArg::PoolResidual => Head::PoolResidual,
            HeadArg::Pool => Head::Pool,
            HeadArg::Residual => Head::Residual,
            HeadArg::Direct => Head::Direct,
        }
    }
}

/// Score augmentation during training (`ScoreAugment`): makes the
/// segmenter's scores of its own training frames look like its scores on
/// new frames, so that the refiner learns to correct rather than copy.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct AugmentArgs {
    /// Each frame's scores raised to 1/T, T log-uniform in [1/F, F] (1: off)
    #[arg(long, value_name = "F", default_value_t = 1.0, value_parser = args::f32_in(1.0, 100.0))]
    pub augment_temperature: f32,
    /// Fraction of points whose own two largest scores trade places
    #[arg(long, value_name = "F", default_value_t = 0.0, value_parser = args::f32_in(0.0, 1.0))]
    pub augment_confusion: f32,
    /// Fraction of points whose own scores become uniform
    #[arg(long, value_name = "F", default_value_t = 0.0, value_parser = args::f32_in(0.0, 1.0))]
    pub augment_drop: f32,
}

impl AugmentArgs {
    pub fn augment(&self) -> ScoreAugment {
        ScoreAugment {
            temperature: self.augment_temperature,
            confusion: self.augment_confusion,
            drop: self.augment_drop,
        }
    }
}

/// `--class-weights`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ClassWeights {
    None,
    InverseSqrt,
}

/// The teacher of `p2net distill`: its run, its probabilities of the
/// training frames (a scores root) and their share of the loss.
pub struct Teacher {
    pub run: PathBuf,
    pub scores: Dataset,
    pub weight: f32,
}

pub fn run(args: Args) -> Result<()> {
    run_with(args, None)
}

/// `p2net train`, or with a teacher `p2net distill`'s training.
pub fn run_with(args: Args, teacher: Option<Teacher>) -> Result<()> {
    let config = args.config.load()?;
    let q = config.num_classes();
    let ds = Dataset::open(&args.dataset).context("--dataset")?;
    let scores = Dataset::open(&args.scores).context("--scores")?;
    let train_ids = p2net_kitti::parse_sequence_list(&args.train)?;
    let val_ids = if args.val.trim().is_empty() {
        Vec::new()
    } else {
        p2net_kitti::parse_sequence_list(&args.val)?
    };
    let device = device_from_name(&args.device)?;
    let all_ids: Vec<String> = train_ids.iter().chain(&val_ids).cloned().collect();
    let ds = args
        .poses
        .dataset(&ds, &all_ids, &args.out.join("odometry"))?;
    // `--paper` is the paper's network, otherwise the defaults are the
    // recommended refiner (docs/strong-segmenters.md).
    let (layout, hidden, head) = if args.paper {
        (
            FeatureLayout::paper(args.layout.prev),
            NetConfig::PAPER_HIDDEN.to_vec(),
            Head::Direct,
        )
    } else {
        (
            args.layout.layout(RECOMMENDED_SPATIAL),
            args.hidden.clone(),
            args.head.head(!val_ids.is_empty()),
        )
    };

    // Everything checked before any work: sequences, labels, poses, q.
    let source = KittiFrames::open(&ds, &scores, &train_ids, layout, &config)?;
    let source = match &teacher {
        None => source,
        Some(t) => source.with_teacher(t.scores.clone(), t.weight)?,
    };
    let val = KittiValidation::open(&ds, &scores, &val_ids, layout, &config, args.val_stride)?;

    let mut run_config = RunConfig {
        p2net_version: p2net_models::P2NET_VERSION.into(),
        net: NetConfig {
            q,
            k: layout.prev,
            hidden,
            neighbours: layout.neighbours,
            spatial: layout.spatial,
            head,
        },
        train: TrainSettings {
            epochs: args.epochs,
            points: args.points,
            lr: args.lr,
            lr_decay: args.lr_decay,
            seed: args.seed,
            val_stride: args.val_stride,
            prefetch: args.prefetch,
            frames_per_step: args.frames_per_step,
            class_weights: match args.class_weights {
                ClassWeights::None => None,
                ClassWeights::InverseSqrt => Some(p2net_models::inverse_sqrt_weights(
                    &source.train_id_counts()?,
                )),
            },
            augment: args.augment.augment(),
        },
        label_config_fingerprint: config.fingerprint(),
        train_sequences: train_ids.clone(),
        val_sequences: val_ids.clone(),
        extra: serde_json::json!({
            "dataset": args.dataset.display().to_string(),
            "scores": args.scores.display().to_string(),
            "label_config": args.config.config.as_ref().map(|p| p.display().to_string()),
            "device": args.device,
        }),
    };
    if let Some(t) = &teacher {
        // Only distilled runs name a teacher: a plain run's config.json is
        // as before (and resumes as before).
        run_config.extra["teacher"] = serde_json::json!({
            "run": t.run.display().to_string(),
            "weight": t.weight,
        });
    }
    let frames = source.num_frames();
    let mut validate =
        |_epoch: usize, net: &FoldedNet| -> Result<f64, SourceError> { Ok(val.miou(net)?) };

    let mut progress = TrainProgress::new(args.epochs);
    let summary = train(
        &args.out,
        &run_config,
        args.resume,
        &device,
        &source,
        &mut validate,
        &mut |ev| progress.event(ev),
    )?;
    progress.finish();
    if args.json {
        let reports = epoch_reports_json(&summary.reports);
        let v = serde_json::json!({
            "out": args.out.display().to_string(),
            "start_epoch": summary.start_epoch,
            "epochs": args.epochs,
            "frames_per_epoch": frames,
            "best_epoch": summary.best_epoch,
            "best_val_miou": summary.best_miou,
            "initial_val_miou": summary.initial_miou,
            "head": head.name(),
            "correction_weight": summary.correction_weight,
            "reports": reports,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "trained {} epochs (from epoch {}) on {frames} frames of {} -> {}",
            summary.reports.len(),
            summary.start_epoch,
            train_ids.join(","),
            args.out.display()
        );
        match summary.correction_weight {
            Some(w) => println!(
                "  head {}: the correction weighted {w} in best.safetensors",
                head.name()
            ),
            None => println!("  head {}", head.name()),
        }
        match (summary.best_epoch, summary.best_miou, summary.initial_miou) {
            (Some(e), Some(m), _) => {
                println!("  best validation mIoU {:.2} % at epoch {e}", 100.0 * m);
            }
            (None, Some(m), Some(_)) => println!(
                "  no epoch beat the untrained network (the segmenter's own scores, \
                 validation mIoU {:.2} %): best.safetensors keeps it",
                100.0 * m
            ),
            _ => {}
        }
    }
    Ok(())
}
