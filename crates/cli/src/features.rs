//! `p2net features`: dump the P²Net input feature matrix of one frame.

use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::{Dataset, ScoreDtype, Scores, write_scores};
use p2net_temporal::{DEFAULT_PREV, feature_column_names, step_for_frame};

use crate::common::ConfigArg;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in SemanticKITTI layout (ROOT/sequences/XX/velodyne, poses.txt, calib.txt)
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Scores root: SCORES/sequences/XX/scores/NNNNNN.npy (N x q, float32 or float16)
    #[arg(long, value_name = "DIR")]
    pub scores: PathBuf,
    /// Sequence id, e.g. 08
    #[arg(long, value_name = "XX")]
    pub sequence: String,
    /// Frame number
    #[arg(long, value_name = "N")]
    pub frame: u32,
    /// Output .npy: N x (K*(q+5)+q+1) float32, written atomically
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Number of previous frames K
    #[arg(long, value_name = "K", default_value_t = DEFAULT_PREV)]
    pub prev: usize,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print a JSON summary instead of text
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let config = args.config.load()?;
    let q = config.num_classes();
    let ds = Dataset::open(&args.dataset)?;
    let seq_id = p2net_kitti::parse_sequence_list(&args.sequence)?;
    anyhow::ensure!(
        seq_id.len() == 1,
        "--sequence takes one sequence, got {}",
        args.sequence
    );
    let seq = ds.sequence(&seq_id[0])?;
    let poses = seq.poses()?;
    let scores = Dataset::open(&args.scores).context("--scores")?;
    let step = step_for_frame(&seq, &poses, Some(&scores), args.frame, args.prev, q)?;
    let features = step.features();
    let (n, cols) = (features.n, features.cols);
    let matrix = Scores::new(n, cols, features.data);
    write_scores(&args.out, &matrix, ScoreDtype::F32)?;
    let used: Vec<String> = step
        .correspondences
        .slots
        .iter()
        .map(|s| s.frame.label.clone())
        .collect();
    if args.json {
        let v = serde_json::json!({
            "out": args.out.display().to_string(),
            "sequence": seq.id,
            "frame": args.frame,
            "points": n,
            "columns": cols,
            "prev": args.prev,
            "classes": q,
            "previous_frames": used,
            "column_names": feature_column_names(q, args.prev),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {}: {n} x {cols} float32 (sequence {}, frame {}, K = {}, q = {q})",
            args.out.display(),
            seq.id,
            args.frame,
            args.prev
        );
        for (j, s) in step.correspondences.slots.iter().enumerate() {
            println!(
                "  t-{}: {} ({} frames back)",
                j + 1,
                s.frame.label,
                s.frames_back
            );
        }
        println!("  columns: for u = t-1..t-K: dx dy dz r_nn d c_nn[0..{q}], then r_t c_t[0..{q}]");
    }
    Ok(())
}
