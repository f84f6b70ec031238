//! `p2net predict`: per-point class scores (and predictions) of a trained
//! base segmenter for every frame of the given sequences.
//!
//! Out-of-fold scores: with several `--model` runs (k segmenters, each
//! trained on all training sequences but one fold), every sequence is
//! scored by the first model that did not train on it, so a refiner
//! trained on these scores sees a segmenter as wrong as it is on new data.

use crate::args;
use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::{Dataset, ScoreDtype};
use p2net_models::segmenters::{Segmenter, Which, device_from_name, predict_sequence};

use crate::common::{ConfigArg, ShardArg, progress};

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F16,
    F32,
}

#[derive(clap::Args)]
pub struct Args {
    /// Run directory of `p2net train-base`. Given several times: each
    /// sequence is scored by the first of them that did not train on it
    /// (out-of-fold scores from segmenters trained on folds)
    #[arg(long, value_name = "RUN", required = true)]
    pub model: Vec<PathBuf>,
    /// Dataset root in SemanticKITTI layout
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Sequences to score
    #[arg(long, value_name = "LIST")]
    pub sequences: String,
    /// Output root: SCORES/sequences/XX/scores/NNNNNN.npy and predictions/NNNNNN.label
    #[arg(long, value_name = "SCORES")]
    pub out: PathBuf,
    /// Score file precision
    #[arg(long, value_enum, default_value = "f16")]
    pub dtype: Dtype,
    /// Which weights of the run: best (validation mIoU) or last (epoch)
    #[arg(long, default_value = "best", value_parser = args::which)]
    pub weights: Which,
    /// Points the network takes per frame [default: the training --points]
    #[arg(long, value_name = "N", value_parser = args::count)]
    pub points: Option<usize>,
    /// cpu (burn flex), cuda (needs a build with --features cuda) or gpu (burn wgpu: --features gpu)
    #[arg(long, default_value = "cpu")]
    pub device: String,
    #[command(flatten)]
    pub shard: ShardArg,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print a JSON summary at the end
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let labels = args.config.load()?;
    let ds = Dataset::open(&args.dataset).context("--dataset")?;
    let ids = args.shard.sequences(&args.sequences)?;
    let device = device_from_name(&args.device)?;
    let which = args.weights;
    let mut segs = Vec::new();
    for model in &args.model {
        let mut seg = Segmenter::load(model, which, &labels, &device)
            .with_context(|| format!("--model {}", model.display()))?;
        if let Some(p) = args.points {
            seg = seg.with_points(p);
        }
        segs.push(seg);
    }
    // Which model scores each sequence: the only one, or the first that
    // did not train on it.
    let mut chosen = Vec::new();
    for id in &ids {
        let pick = if segs.len() == 1 {
            Some(0)
        } else {
            segs.iter()
                .position(|s| !s.run.train_sequences.contains(id))
        };
        chosen.push(pick.with_context(|| {
            format!(
                "sequence {id}: every --model trained on it; out-of-fold scores need a model that did not"
            )
        })?);
    }
    let dtype = match args.dtype {
        Dtype::F16 => ScoreDtype::F16,
        Dtype::F32 => ScoreDtype::F32,
    };
    // Every sequence checked before any work.
    let mut total = 0usize;
    for id in &ids {
        total += ds.sequence(id)?.frames.len();
    }
    let out = Dataset::new(&args.out);
    let bar = progress(total as u64, "predict");
    let mut results = Vec::new();
    for (id, &m) in ids.iter().zip(&chosen) {
        let seg = &segs[m];
        let r = predict_sequence(seg, &ds, id, &out, dtype, &labels, &mut |_| bar.inc(1))?;
        let ms = 1000.0 * r.timing.total() / r.frames.max(1) as f64;
        let miou = r
            .confusion
            .as_ref()
            .map(|c| c.report(&labels.learning_ignore).miou);
        let by = if segs.len() > 1 {
            format!(" (scored by {})", args.model[m].display())
        } else {
            String::new()
        };
        let line = format!(
            "sequence {id}{by}: {} frames, {} points, {ms:.1} ms/frame (network {:.1} ms){}",
            r.frames,
            r.points,
            1000.0 * r.timing.network / r.frames.max(1) as f64,
            miou.map(|m| format!(", mIoU {:.2} %", 100.0 * m))
                .unwrap_or_default()
        );
        if bar.is_hidden() {
            eprintln!("{line}");
        } else {
            bar.println(line);
        }
        results.push((r, miou, ms, m));
    }
    bar.finish_and_clear();
    if args.json {
        let seqs: Vec<_> = results
            .iter()
            .map(|(r, miou, ms, m)| {
                serde_json::json!({
                    "sequence": r.sequence, "frames": r.frames, "points": r.points,
                    "model": args.model[*m].display().to_string(),
                    "ms_per_frame": ms,
                    "ms_per_frame_network": 1000.0 * r.timing.network / r.frames.max(1) as f64,
                    "seconds": r.seconds, "miou": miou,
                })
            })
            .collect();
        let v = serde_json::json!({
            "model": args.model[0].display().to_string(),
            "models": args.model.iter().map(|m| m.display().to_string()).collect::<Vec<_>>(),
            "arch": segs[0].arch(),
            "points": segs[0].points,
            "out": args.out.display().to_string(),
            "sequences": seqs,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{} scores of {} frames -> {}",
            segs[0].arch(),
            total,
            args.out.display()
        );
    }
    Ok(())
}
