//! `p2net distill`: a (small) P²Net trained on a teacher run's refined
//! probabilities beside the labels.

use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::Dataset;
use p2net_refiner::{Refiner, RefinerOptions};

use crate::common::progress;
use crate::{args, train};

#[derive(clap::Args)]
pub struct Args {
    /// The teacher: a `p2net train` (or distill) run directory, e.g. a
    /// paper-width network; refined in float32 with its best weights
    #[arg(long, value_name = "RUN")]
    pub teacher: PathBuf,
    /// The teacher's share of the loss of each labelled point: (1 - F) x
    /// cross-entropy with the label + F x cross-entropy with the teacher's
    /// probabilities
    #[arg(long, value_name = "F", default_value_t = 0.5, value_parser = args::f32_in(0.0, 1.0))]
    pub teacher_weight: f32,
    /// Everything `p2net train` takes (--hidden for the student's widths)
    #[command(flatten)]
    pub train: train::Args,
}

/// Where the teacher's probabilities go inside the student's run
/// directory (kept there, so that `--resume` does not refine again).
pub const TEACHER_SCORES: &str = "teacher-scores";

pub fn run(args: Args) -> Result<()> {
    let t = &args.train;
    // A device this build or machine lacks, before the teacher's work.
    p2net_models::device_from_name(&t.device)?;
    let config = t.config.load()?;
    let ds = Dataset::open(&t.dataset).context("--dataset")?;
    let scores = Dataset::open(&t.scores).context("--scores")?;
    let train_ids = p2net_kitti::parse_sequence_list(&t.train)?;
    let ds = t.poses.dataset(&ds, &train_ids, &t.out.join("odometry"))?;
    let options = RefinerOptions {
        config: config.clone(),
        ..RefinerOptions::default()
    };
    let mut teacher = Refiner::load(Some(&args.teacher), options)
        .with_context(|| format!("--teacher {}", args.teacher.display()))?;
    let out = t.out.join(TEACHER_SCORES);
    let bar = progress(0, "teacher");
    let root = p2net_models::kitti::write_teacher_scores(
        &mut teacher,
        &ds,
        &scores,
        &train_ids,
        &out,
        |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    )?;
    bar.finish_and_clear();
    eprintln!(
        "teacher {}: refined probabilities of {} in {}",
        args.teacher.display(),
        train_ids.join(","),
        out.display()
    );
    train::run_with(
        args.train,
        Some(train::Teacher {
            run: args.teacher,
            scores: root,
            weight: args.teacher_weight,
        }),
    )
}
