//! `p2net export`: a coloured binary PLY of one frame.

use std::path::PathBuf;

use anyhow::Result;
use p2net_kitti::{Dataset, read_labels};
use p2net_viz::{PlyProperty, class_colors, write_ply};

use crate::common::ConfigArg;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// Predictions root; the cloud is coloured by them (else by ground truth)
    #[arg(long, value_name = "DIR")]
    predictions: Option<PathBuf>,
    #[arg(long, value_name = "XX")]
    sequence: String,
    #[arg(long, value_name = "N")]
    frame: u32,
    /// Output .ply
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    #[command(flatten)]
    config: ConfigArg,
}

pub fn run(args: Args) -> Result<()> {
    let config = args.config.load()?;
    let ds = Dataset::open(&args.dataset)?;
    let seq = ds.sequence(&args.sequence)?;
    if !seq.frames.contains(&args.frame) {
        anyhow::bail!("sequence {} has no frame {}", seq.id, args.frame);
    }
    let scan = seq.read_scan(args.frame)?;
    let n = scan.len();
    let gt = if seq.label_path(args.frame).is_file() {
        Some(seq.read_labels(args.frame, n)?)
    } else {
        None
    };
    let pred = args
        .predictions
        .as_ref()
        .map(|p| {
            read_labels(
                &Dataset::new(p).frame_path(&seq.id, "predictions", args.frame, "label"),
                Some(n),
            )
        })
        .transpose()?;
    let semantic = |v: &Vec<u32>| {
        v.iter()
            .map(|&l| p2net_kitti::semantic_id(l))
            .collect::<Vec<u32>>()
    };
    let (rgb, label) = match (&pred, &gt) {
        (Some(p), _) | (None, Some(p)) => (class_colors(&config, p), Some(semantic(p))),
        (None, None) => {
            let grey = |r: f32| (40.0 + 215.0 * r.clamp(0.0, 1.0)) as u8;
            (scan.remission.iter().map(|r| [grey(*r); 3]).collect(), None)
        }
    };
    let gt_sem = gt.as_ref().map(semantic);
    let mut extra = vec![PlyProperty::F32("intensity", &scan.remission)];
    if let Some(l) = &label {
        extra.push(PlyProperty::U32("label", l));
    }
    if let (Some(g), Some(_)) = (&gt_sem, &pred) {
        extra.push(PlyProperty::U32("gt_label", g));
    }
    write_ply(&args.out, &scan.xyz, &rgb, &extra)?;
    eprintln!("wrote {} ({n} points)", args.out.display());
    Ok(())
}
