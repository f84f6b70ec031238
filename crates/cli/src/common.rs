//! Helpers shared by the subcommands.

use std::path::{Path, PathBuf};

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use p2net_kitti::{Dataset, LabelConfig, Sequence};

/// The label config given with `--config`, or the official SemanticKITTI one
/// built into the binary.
pub fn label_config(path: Option<&Path>) -> Result<LabelConfig> {
    Ok(match path {
        Some(p) => LabelConfig::from_path(p)?,
        None => LabelConfig::semantic_kitti(),
    })
}

/// `--config PATH`, shared by every command that reads labels or scores.
#[derive(clap::Args, Debug, Clone)]
pub struct ConfigArg {
    /// Label configuration in semantic-kitti.yaml format [default: the official one, built in]
    #[arg(long, value_name = "YAML")]
    pub config: Option<PathBuf>,
}

impl ConfigArg {
    pub fn load(&self) -> Result<LabelConfig> {
        label_config(self.config.as_deref())
    }
}

/// `--prev`, `--neighbours`, `--spatial`: which neighbours the P²Net
/// feature holds (`p2net_temporal::FeatureLayout`; the defaults are the
/// paper's), shared by `train`, `features` and `ablate`.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct LayoutArgs {
    /// Number of previous frames K
    #[arg(long, value_name = "K", default_value_t = p2net_temporal::DEFAULT_PREV, value_parser = crate::args::prev_frames)]
    pub prev: usize,
    /// Nearest points taken in each previous frame, nearest first (1 = the paper)
    #[arg(long, value_name = "k", default_value_t = 1, value_parser = crate::args::neighbours)]
    pub neighbours: usize,
    /// Nearest other points of the current frame taken too, with their
    /// offsets and scores (0 = the paper) [default: `p2net train` 4, the
    /// recommended refiner; elsewhere 0]
    #[arg(long, value_name = "k", value_parser = crate::args::spatial)]
    pub spatial: Option<usize>,
}

impl LayoutArgs {
    /// The layout asked for, with `default_spatial` spatial neighbours
    /// where `--spatial` was not given.
    pub fn layout(&self, default_spatial: usize) -> p2net_temporal::FeatureLayout {
        p2net_temporal::FeatureLayout {
            prev: self.prev,
            neighbours: self.neighbours,
            spatial: self.spatial.unwrap_or(default_spatial),
        }
    }
}

/// `--shard I/N`: this job's part of `--sequences` (job arrays: SLURM,
/// Kubernetes jobs).
#[derive(clap::Args, Debug, Clone)]
pub struct ShardArg {
    /// Take only shard I of N of the sequences (0 <= I < N): those at
    /// positions I, I+N, I+2N, ... of --sequences
    #[arg(long, value_name = "I/N")]
    pub shard: Option<p2net_kitti::Shard>,
}

impl ShardArg {
    /// The sequences of `spec` this job works on (all without `--shard`).
    pub fn sequences(&self, spec: &str) -> Result<Vec<String>> {
        let ids = p2net_kitti::parse_sequence_list(spec)?;
        Ok(match &self.shard {
            Some(s) => s.select(&ids),
            None => ids,
        })
    }
}

/// A progress bar on stderr; indicatif draws nothing when stderr is not a
/// terminal, so logs and pipes stay clean.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {per_sec} ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// The single sequence named by `--sequence` (a list with one entry).
pub fn one_sequence(ds: &Dataset, spec: &str) -> Result<Sequence> {
    let ids = p2net_kitti::parse_sequence_list(spec)?;
    anyhow::ensure!(ids.len() == 1, "--sequence takes one sequence, got {spec}");
    Ok(ds.sequence(&ids[0])?)
}

/// Reports a training run of the engine: the warm-up estimate before the
/// first step, a progress bar over the steps, one line per epoch (printed
/// with eprintln when the bar is hidden: indicatif drops its println then).
pub struct TrainProgress {
    bar: ProgressBar,
    epochs: usize,
}

impl TrainProgress {
    pub fn new(epochs: usize) -> TrainProgress {
        TrainProgress {
            bar: progress(0, "train"),
            epochs,
        }
    }

    fn line(&self, line: String) {
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    pub fn event(&mut self, ev: p2net_models::TrainEvent<'_>) {
        use p2net_models::TrainEvent;
        match ev {
            TrainEvent::Estimate(e) => {
                self.bar
                    .set_length((e.steps_per_epoch * self.epochs) as u64);
                self.line(format!(
                    "estimate from a timed warm-up step: {:.2} s per step, {} per epoch of {} steps \
                     (validation extra), {} for the {} epoch(s) to run; matmul rate {:.0} GFLOP/s",
                    e.seconds_per_step,
                    duration(e.epoch_seconds),
                    e.steps_per_epoch,
                    duration(e.total_seconds),
                    e.epochs,
                    e.matmul_gflops
                ));
            }
            TrainEvent::Step {
                epoch,
                step,
                steps,
                loss,
            } => {
                self.bar.set_length((steps * self.epochs) as u64);
                self.bar.set_position((epoch * steps + step + 1) as u64);
                self.bar.set_message(format!("ep {epoch} loss {loss:.3}"));
            }
            TrainEvent::Validating { epoch } => self.bar.set_message(format!("ep {epoch} val")),
            TrainEvent::Initial { val_miou } => self.line(format!(
                "untrained network (the segmenter's own scores): val mIoU {:.2} %, \
                 the baseline every epoch must beat to become best.safetensors",
                100.0 * val_miou
            )),
            TrainEvent::Epoch(r) => self.line(format!(
                "epoch {:>3}  loss {:.4}  lr {:.3e}  {}  {:.1} s (val {:.1} s)  \
                 {:.0} points/s{}{}",
                r.epoch,
                r.loss,
                r.lr,
                // NaN: a run without validation sequences.
                if r.val_miou.is_nan() {
                    "no validation".to_string()
                } else {
                    format!("val mIoU {:.2} %", 100.0 * r.val_miou)
                },
                r.seconds,
                r.val_seconds,
                r.points_per_s,
                r.matmul_fraction
                    .map(|f| format!(" ({:.0} % of the matmul rate)", 100.0 * f))
                    .unwrap_or_default(),
                if r.best { "  (best)" } else { "" }
            )),
        }
    }

    pub fn finish(self) {
        self.bar.finish_and_clear();
    }
}

/// `12.3 s`, `4.5 min` or `6.7 h`.
pub fn duration(seconds: f64) -> String {
    if !seconds.is_finite() {
        "unknown".into()
    } else if seconds < 120.0 {
        format!("{seconds:.1} s")
    } else if seconds < 7200.0 {
        format!("{:.1} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

/// The per-epoch reports of a run as JSON, for `--json` summaries.
pub fn epoch_reports_json(reports: &[p2net_models::EpochReport]) -> Vec<serde_json::Value> {
    reports
        .iter()
        .map(|r| {
            serde_json::json!({
                "epoch": r.epoch, "loss": r.loss, "lr": r.lr, "val_miou": r.val_miou,
                "seconds": r.seconds, "val_seconds": r.val_seconds, "best": r.best,
                "points_per_s": r.points_per_s, "matmul_fraction": r.matmul_fraction,
            })
        })
        .collect()
}
