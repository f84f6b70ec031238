//! `p2net features`: dump the P²Net input feature matrix of one frame.

use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::{Dataset, ScoreDtype, write_scores};
use p2net_temporal::step_for_frame;

use crate::common::{ConfigArg, LayoutArgs, one_sequence};

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in SemanticKITTI layout (ROOT/sequences/XX/velodyne, poses.txt, calib.txt)
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Scores root: SCORES/sequences/XX/scores/NNNNNN.npy (N x q, float32, float16 or float64)
    #[arg(long, value_name = "DIR")]
    pub scores: PathBuf,
    /// Sequence id, e.g. 08
    #[arg(long, value_name = "XX")]
    pub sequence: String,
    /// Frame number
    #[arg(long, value_name = "N")]
    pub frame: u32,
    /// Output .npy: N x ((K*k+s)*(q+5)+q+1) float32 (K*(q+5)+q+1 for the
    /// paper's feature), written atomically
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// The feature: previous frames, neighbours in each, spatial neighbours
    /// (as given to `p2net train`)
    #[command(flatten)]
    pub layout: LayoutArgs,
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
    let seq = one_sequence(&ds, &args.sequence)?;
    let poses = seq.poses()?;
    let scores = Dataset::open(&args.scores).context("--scores")?;
    let layout = args.layout.layout(0);
    let step = step_for_frame(&seq, &poses, Some(&scores), args.frame, &layout, q)?;
    let features = step.features();
    let (n, cols) = (features.n, features.cols);
    write_scores(&args.out, &features.into_matrix(), ScoreDtype::F32)?;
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
            "prev": layout.prev,
            "neighbours": layout.neighbours,
            "spatial": layout.spatial,
            "classes": q,
            "previous_frames": used,
            "layout": layout.describe(q),
            "column_names": layout.column_names(q),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {}: {n} x {cols} float32 (sequence {}, frame {}, K = {}, k = {}, s = {}, q = {q})",
            args.out.display(),
            seq.id,
            args.frame,
            layout.prev,
            layout.neighbours,
            layout.spatial
        );
        for (j, s) in step.correspondences.slots.iter().enumerate() {
            println!(
                "  t-{}: {} ({} frames back)",
                j + 1,
                s.frame.label,
                s.frames_back
            );
        }
        println!("  columns: {}", layout.describe(q));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use p2net_kitti::{Calib, Scores, read_matrix, write_calib, write_poses, write_scan};
    use p2net_temporal::{FeatureLayout, features_for_frame, synthetic};

    /// A small synthetic sequence (16 beams x 256) with random scores.
    fn dataset(dir: &std::path::Path, q: usize) -> (PathBuf, PathBuf) {
        let (root, scores) = (dir.join("data"), dir.join("scores"));
        let street = synthetic::Street::new(3, 20.0);
        let seq = root.join("sequences/00");
        let mut poses = Vec::new();
        for i in 0..4 {
            let scan = synthetic::scan(&street, i, 16, 256, 5);
            write_scan(&seq.join(format!("velodyne/{i:06}.bin")), &scan).unwrap();
            let sc = synthetic::scores(scan.len(), q, i as u64);
            write_scores(
                &scores.join(format!("sequences/00/scores/{i:06}.npy")),
                &sc,
                ScoreDtype::F32,
            )
            .unwrap();
            poses.push(synthetic::pose(i));
        }
        // Tr = identity: the camera poses are the Velodyne poses.
        write_poses(&seq.join("poses.txt"), &poses).unwrap();
        let p = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        write_calib(
            &seq.join("calib.txt"),
            &Calib::new(synthetic::pose(0), [p; 4]),
        )
        .unwrap();
        (root, scores)
    }

    fn args(
        root: &std::path::Path,
        scores: &std::path::Path,
        frame: u32,
        out: PathBuf,
        layout: FeatureLayout,
    ) -> Args {
        Args {
            dataset: root.to_path_buf(),
            scores: scores.to_path_buf(),
            sequence: "00".into(),
            frame,
            out,
            layout: LayoutArgs {
                prev: layout.prev,
                neighbours: layout.neighbours,
                spatial: Some(layout.spatial),
            },
            config: ConfigArg { config: None },
            json: false,
        }
    }

    #[test]
    fn writes_the_feature_matrix() {
        let tmp = tempfile::tempdir().unwrap();
        let (root, scores) = dataset(tmp.path(), 20);
        let ds = Dataset::open(&root).unwrap();
        let seq = ds.sequence("00").unwrap();
        let poses = seq.poses().unwrap();
        let sd = Dataset::open(&scores).unwrap();
        let variant = |prev, neighbours, spatial| FeatureLayout {
            prev,
            neighbours,
            spatial,
        };
        for (frame, layout, cols) in [
            (0, FeatureLayout::paper(2), 2 * 25 + 21),
            (1, FeatureLayout::paper(2), 2 * 25 + 21),
            (3, FeatureLayout::paper(2), 2 * 25 + 21),
            (3, FeatureLayout::paper(3), 3 * 25 + 21),
            (3, variant(2, 3, 0), 6 * 25 + 21),
            (2, variant(1, 1, 4), 5 * 25 + 21),
            (3, variant(2, 2, 2), 6 * 25 + 21),
        ] {
            let out = tmp.path().join(format!("f{frame}_{layout:?}.npy"));
            run(args(&root, &scores, frame, out.clone(), layout)).unwrap();
            let m = read_matrix(&out, None, None).unwrap();
            let want = features_for_frame(&seq, &poses, Some(&sd), frame, &layout, 20).unwrap();
            assert_eq!((m.n, m.q), (want.n, cols), "{layout:?}");
            assert_eq!(m.data, want.data, "frame {frame}, {layout:?}");
        }
    }

    #[test]
    fn refuses_wrong_scores_naming_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let (root, scores) = dataset(tmp.path(), 20);
        let bad = scores.join("sequences/00/scores/000002.npy");
        write_scores(&bad, &Scores::new(3, 20, vec![0.05; 60]), ScoreDtype::F32).unwrap();
        let out = tmp.path().join("f.npy");
        let e = run(args(
            &root,
            &scores,
            3,
            out.clone(),
            FeatureLayout::paper(2),
        ))
        .unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains(&bad.display().to_string()) && msg.contains("3 rows"),
            "{msg}"
        );
        assert!(!out.exists(), "nothing written on error");
        // q of the scores differs from the label config's.
        let (root, scores) = dataset(&tmp.path().join("q5"), 5);
        let e = run(args(&root, &scores, 1, out, FeatureLayout::paper(2))).unwrap_err();
        assert!(format!("{e:#}").contains("20 train ids"), "{e:#}");
    }
}
