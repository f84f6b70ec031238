//! `p2net calibrate`: what the fast inference settings need from data,
//! measured on a trained run's validation sequences and written to
//! `RUN/calibration.json`: the activation range of every hidden channel
//! (for `--precision int8`) and the skip rule (for `--skip auto`): the
//! loosest of a grid that, with the int8 network on the points it does not
//! skip, keeps validation mIoU within `--tolerance` of running every point
//! through the float32 network and leaves at least `--min-agreement` of the
//! labels as that network gives them.

use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_models::{Calibration, Which};
use p2net_refiner::{CalibrateOptions, calibrate};

use crate::args;
use crate::common::{ConfigArg, progress};

#[derive(clap::Args)]
pub struct Args {
    /// Run directory of `p2net train`
    #[arg(long, value_name = "RUN")]
    pub model: PathBuf,
    /// Dataset root in SemanticKITTI layout (with labels)
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    #[command(flatten)]
    pub poses: crate::poses::PosesArg,
    /// Scores root: SCORES/sequences/XX/scores/NNNNNN.npy
    #[arg(long, value_name = "DIR")]
    pub scores: PathBuf,
    /// Sequences to calibrate on [default: the run's validation sequences]
    #[arg(long, value_name = "LIST")]
    pub sequences: Option<String>,
    /// Which weights of the run
    #[arg(long, default_value = "best", value_parser = args::which)]
    pub weights: Which,
    /// Use every S-th frame (all frames still pass through the stream)
    #[arg(long, value_name = "S", default_value_t = 1, value_parser = args::count)]
    pub frame_stride: usize,
    /// The skip rule may cost at most this many mIoU points on these sequences
    #[arg(long, value_name = "POINTS", default_value_t = 0.1, value_parser = args::float_in(0.0, 100.0))]
    pub tolerance: f64,
    /// ... and, with the int8 network, must leave at least this fraction of
    /// labels as the float32 network on every point gives them
    #[arg(long, value_name = "F", default_value_t = 0.998, value_parser = args::float_in(0.0, 1.0))]
    pub min_agreement: f64,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print the calibration as JSON
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let config = args.config.load()?;
    let which = args.weights;
    let sequences = args
        .sequences
        .as_deref()
        .map(p2net_kitti::parse_sequence_list)
        .transpose()?;
    // The poses of the sequences calibrated on (the run's validation ones
    // by default), estimated into the run directory with `odometry`.
    let poses_at = if args.poses.poses.is_some() {
        let ids = match &sequences {
            Some(ids) => ids.clone(),
            None => p2net_models::load_run_config(&args.model)?.val_sequences,
        };
        let ds = p2net_kitti::Dataset::open(&args.dataset).context("--dataset")?;
        args.poses
            .dataset(&ds, &ids, &args.model.join("odometry"))?
            .poses_at
    } else {
        None
    };
    let options = CalibrateOptions {
        poses_at,
        weights: which,
        sequences,
        frame_stride: args.frame_stride,
        tolerance: args.tolerance,
        min_agreement: args.min_agreement,
        config,
    };
    let bar = progress(0, "calibrate");
    let done = calibrate(
        &args.model,
        &args.dataset,
        &args.scores,
        &options,
        &mut |done, total| {
            bar.set_length(total);
            bar.set_position(done);
        },
    )
    .with_context(|| format!("calibrating --model {}", args.model.display()))?;
    bar.finish_and_clear();
    let cal = &done.calibration;
    let full_miou = done.fp32_miou;
    if args.json {
        println!("{}", serde_json::to_string_pretty(cal)?);
        return Ok(());
    }
    println!(
        "calibrated {} on {} frames ({} points) of {} -> {}",
        which.file_name(),
        cal.frames,
        cal.points,
        cal.sequences.join(","),
        Calibration::path(&args.model).display()
    );
    println!(
        "  int8: activation ranges of {} hidden layers; int8 gives {:.2} % of the labels as float32",
        cal.ranges.max.len(),
        100.0 * cal.int8_agreement.unwrap_or(f64::NAN)
    );
    match cal.skip.chosen() {
        Some(t) => println!(
            "  skip rule: {}; skips {:.1} % of points; with int8, {:.2} % of labels as float32 on every point, \
             mIoU {:.2} % vs {:.2} %",
            t.rule.describe(),
            100.0 * t.skipped,
            100.0 * t.agreement,
            100.0 * t.miou,
            100.0 * full_miou
        ),
        None => println!(
            "  skip rule: none keeps mIoU within {} points of {:.2} % and (with int8) {} of the labels; \
             --skip auto skips nothing",
            args.tolerance,
            100.0 * full_miou,
            args.min_agreement
        ),
    }
    Ok(())
}
