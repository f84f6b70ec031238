//! `p2net render`: the paper's bird's-eye figure panels for one frame.

use crate::args;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use p2net_kitti::{Dataset, LabelConfig, Sequence, read_labels};
use p2net_viz::{BevView, FrameFigure, LabelledCloud};

use crate::common::ConfigArg;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (scans, and ground truth if present)
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// Base predictions root (PRED/sequences/XX/predictions/*.label)
    #[arg(long, value_name = "DIR")]
    predictions: Option<PathBuf>,
    /// Refined predictions root, same layout
    #[arg(long, value_name = "DIR")]
    refined: Option<PathBuf>,
    #[arg(long, value_name = "XX")]
    sequence: String,
    #[arg(long, value_name = "N")]
    frame: u32,
    /// Output PNG
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Half the width of the square window, in metres
    #[arg(long, value_name = "M", default_value_t = 35.0, value_parser = args::distance)]
    extent: f32,
    /// Panel size in pixels
    #[arg(long, default_value_t = 480, value_parser = args::int_in(16, 8192))]
    pixels: usize,
    #[command(flatten)]
    config: ConfigArg,
}

fn prediction_path(root: &Path, seq: &str, frame: u32) -> PathBuf {
    Dataset::new(root).frame_path(seq, "predictions", frame, "label")
}

/// Everything the figure of frame `t` needs, read and checked.
pub struct FigureData {
    pub xyz: Vec<[f32; 3]>,
    pub ground_truth: Option<Vec<u32>>,
    pub prediction: Option<Vec<u32>>,
    pub refined: Option<Vec<u32>>,
    pub previous: Vec<(String, Vec<[f32; 3]>, Vec<u32>)>,
}

pub fn load_figure_data(
    seq: &Sequence,
    frame: u32,
    predictions: Option<&Path>,
    refined: Option<&Path>,
) -> Result<FigureData> {
    if !seq.frames.contains(&frame) {
        anyhow::bail!(
            "sequence {} has no frame {frame} (it has {} scans)",
            seq.id,
            seq.frames.len()
        );
    }
    let scan = seq.read_scan(frame)?;
    let n = scan.len();
    let ground_truth = if seq.label_path(frame).is_file() {
        Some(seq.read_labels(frame, n)?)
    } else {
        None
    };
    let prediction = predictions
        .map(|p| read_labels(&prediction_path(p, &seq.id, frame), Some(n)))
        .transpose()?;
    let refined = refined
        .map(|p| read_labels(&prediction_path(p, &seq.id, frame), Some(n)))
        .transpose()?;
    let mut previous = Vec::new();
    if let Some(p) = predictions
        && seq.poses_path().is_file()
    {
        let poses = seq.poses()?;
        for back in [2u32, 1] {
            let Some(u) = frame.checked_sub(back).filter(|u| seq.frames.contains(u)) else {
                continue;
            };
            let prev = seq.read_scan(u)?;
            let labels = read_labels(&prediction_path(p, &seq.id, u), Some(prev.len()))?;
            let xyz = p2net_temporal::transform_points(
                poses.velo_t_from_velo_u(frame as usize, u as usize),
                &prev.xyz,
            );
            previous.push((format!("prediction t-{back}"), xyz, labels));
        }
    }
    Ok(FigureData {
        xyz: scan.xyz,
        ground_truth,
        prediction,
        refined,
        previous,
    })
}

pub fn figure_image(
    data: &FigureData,
    config: &LabelConfig,
    view: BevView,
    refined_name: &str,
) -> image::RgbImage {
    FrameFigure {
        config,
        view,
        xyz: &data.xyz,
        ground_truth: data.ground_truth.as_deref(),
        prediction: data.prediction.as_deref(),
        refined: data.refined.as_deref(),
        previous: data
            .previous
            .iter()
            .map(|(title, xyz, raw)| LabelledCloud {
                title: title.clone(),
                xyz,
                raw,
            })
            .collect(),
        refined_name: refined_name.to_string(),
    }
    .render()
}

pub fn run(args: Args) -> Result<()> {
    let config = args.config.load()?;
    let ds = Dataset::open(&args.dataset)?;
    let seq = ds.sequence(&args.sequence)?;
    let data = load_figure_data(
        &seq,
        args.frame,
        args.predictions.as_deref(),
        args.refined.as_deref(),
    )?;
    let view = BevView {
        center: [args.extent * 0.3, 0.0],
        half_extent_m: args.extent,
        pixels: args.pixels as u32,
    };
    let img = figure_image(&data, &config, view, "refined");
    p2net_viz::write_png(&args.out, &img)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "wrote {} ({} x {} px)",
        args.out.display(),
        img.width(),
        img.height()
    );
    Ok(())
}
