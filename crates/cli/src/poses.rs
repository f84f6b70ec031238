//! `--poses FILE|DIR|odometry` (every command that reads poses) and
//! `p2net odometry`: the poses of a dataset without its own, estimated
//! from the scans.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::ProgressBar;
use p2net_kitti::Dataset;
use p2net_odometry::{
    OdometryConfig, OdometryReport, PoseProgress, PoseSource, SequenceSummary, dataset_with_poses,
};

use crate::common::progress;

/// `--poses`, shared by every command that reads poses.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct PosesArg {
    /// Where the poses come from: the dataset's own poses.txt (default), a
    /// poses file (one sequence), a directory in the SemanticKITTI layout,
    /// or `odometry`: estimated from the scans (LiDAR odometry), cached
    /// beside the outputs
    #[arg(long, value_name = "FILE|DIR|odometry")]
    pub poses: Option<String>,
}

impl PosesArg {
    /// `ds` reading the poses of `ids` from `--poses`; with `odometry`,
    /// estimated first (those not in `cache` already) with a progress bar
    /// and a summary per sequence on stderr.
    pub fn dataset(&self, ds: &Dataset, ids: &[String], cache: &Path) -> Result<Dataset> {
        let Some(spec) = &self.poses else {
            return Ok(ds.clone());
        };
        let source = PoseSource::parse(spec)?;
        let mut bars = Bars::default();
        let out = dataset_with_poses(ds, ids, &source, cache, &mut bars)?;
        if matches!(source, PoseSource::Odometry(_)) {
            eprintln!(
                "poses: estimated by the odometry, cached in {}",
                cache.display()
            );
        }
        Ok(out)
    }
}

/// A progress bar per sequence and its summary when done.
#[derive(Default)]
struct Bars {
    bar: Option<ProgressBar>,
}

impl PoseProgress for Bars {
    fn start(&mut self, id: &str, frames: usize) {
        self.bar = Some(progress(frames as u64, &format!("odometry {id}")));
    }
    fn advance(&mut self, done: usize) {
        if let Some(bar) = &self.bar {
            bar.set_position(done as u64);
        }
    }
    fn finish(&mut self, report: &OdometryReport) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        eprintln!("{}", summary_line(&report.id, &report.summary()));
        for line in flag_lines(&report.summary()) {
            eprintln!("  {line}");
        }
    }
}

/// One line per sequence: frames, path length, mean residual, flags.
pub fn summary_line(id: &str, s: &SequenceSummary) -> String {
    let mut line = format!(
        "sequence {id}: {} frames, path {:.1} m, mean ICP residual {:.3} m, {} frames flagged",
        s.frames,
        s.path_length,
        s.mean_residual,
        s.flagged_frames()
    );
    if s.dropped_non_finite > 0 {
        line.push_str(&format!(
            ", {} non-finite points dropped",
            s.dropped_non_finite
        ));
    }
    line
}

/// The flagged frames, at most 20 lines.
pub fn flag_lines(s: &SequenceSummary) -> Vec<String> {
    const MAX: usize = 20;
    let mut out: Vec<String> = s
        .flagged
        .iter()
        .take(MAX)
        .map(|(frame, flag)| format!("frame {frame}: {flag}"))
        .collect();
    if s.flagged.len() > MAX {
        out.push(format!("... and {} more flags", s.flagged.len() - MAX));
    }
    out
}

/// `p2net odometry`: poses for a dataset without them.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in SemanticKITTI layout (its poses.txt, if any, is not read or written)
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Sequences, e.g. 00,01 or 00-10
    #[arg(long, value_name = "LIST")]
    pub sequences: String,
    /// Output root: OUT/sequences/XX/poses.txt (SemanticKITTI convention) and calib.txt
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// KITTI's scans: raise each point's elevation by 0.205 deg (KISS-ICP's
    /// correction of the HDL-64's intrinsic calibration in KITTI)
    #[arg(long)]
    pub kitti: bool,
    /// Print the summary as JSON on stdout
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let ds = Dataset::open(&args.dataset).context("--dataset")?;
    let ids = p2net_kitti::parse_sequence_list(&args.sequences)?;
    let config = if args.kitti {
        OdometryConfig::kitti()
    } else {
        OdometryConfig::default()
    };
    let mut bars = Bars::default();
    let mut json = Vec::new();
    for id in &ids {
        let seq = ds.sequence(id)?;
        let t0 = std::time::Instant::now();
        let report = p2net_odometry::ensure_cached(&seq, config, &args.out, &mut bars)?;
        let seconds = t0.elapsed().as_secs_f64();
        match report {
            None => eprintln!(
                "sequence {id}: poses already in {} from the same scans",
                args.out.display()
            ),
            Some(report) => {
                let s = report.summary();
                json.push(serde_json::json!({
                    "sequence": id,
                    "frames": s.frames,
                    "path_length_m": s.path_length,
                    "mean_residual_m": s.mean_residual,
                    "flagged": s.flagged.iter().map(|(f, flag)| serde_json::json!({"frame": f, "flag": flag.to_string()})).collect::<Vec<_>>(),
                    "dropped_non_finite": s.dropped_non_finite,
                    "ms_per_frame": 1e3 * seconds / s.frames.max(1) as f64,
                }));
            }
        }
    }
    eprintln!("poses written to {}", args.out.join("sequences").display());
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "sequences": json }))?
        );
    }
    Ok(())
}
