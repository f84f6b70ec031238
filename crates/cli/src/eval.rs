//! `p2net eval`: the official SemanticKITTI metric.

use std::path::PathBuf;

use anyhow::Result;
use p2net_kitti::{Dataset, LabelConfig, parse_sequence_list};
use p2net_metrics::{EvalSummary, evaluate_dataset};

use crate::common::{ConfigArg, progress};

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root with ground truth (DATASET/sequences/XX/labels)
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// Predictions root (PRED/sequences/XX/predictions/NNNNNN.label, raw ids)
    #[arg(long, value_name = "DIR")]
    predictions: PathBuf,
    /// Sequences to score, e.g. 04,05 or 00-03,06
    #[arg(long, value_name = "LIST")]
    sequences: String,
    #[command(flatten)]
    config: ConfigArg,
    /// Print one JSON object instead of the table
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let config = args.config.load()?;
    let sequences = parse_sequence_list(&args.sequences)?;
    let dataset = Dataset::open(&args.dataset)?;
    let predictions = Dataset::open(&args.predictions)?;
    let bar = progress(0, "eval");
    let summary = evaluate_dataset(&dataset, &predictions, &sequences, &config, &|| bar.inc(1))?;
    bar.finish_and_clear();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&summary_json(&summary, &config))?
        );
    } else {
        print!("{}", summary_table(&summary, &config, &sequences));
    }
    Ok(())
}

pub fn summary_json(summary: &EvalSummary, config: &LabelConfig) -> serde_json::Value {
    let r = &summary.report;
    let iou: serde_json::Map<String, serde_json::Value> = r
        .scored
        .iter()
        .map(|c| (config.class_name(*c), r.iou[*c].into()))
        .collect();
    serde_json::json!({
        "miou": r.miou,
        "acc": r.acc,
        "iou": iou,
        "frames": summary.frames,
        "points": summary.points,
        "valid_points": r.valid_points,
        "predicted_ignored": r.predicted_ignored,
    })
}

/// The paper's Table III layout: mIoU, then IoU per class, in percent.
pub fn iou_table(rows: &[(String, &p2net_metrics::MetricReport)], config: &LabelConfig) -> String {
    let Some((_, first)) = rows.first() else {
        return String::new();
    };
    let names: Vec<String> = first.scored.iter().map(|c| config.class_name(*c)).collect();
    let label_width = rows.iter().map(|(l, _)| l.len()).max().unwrap_or(0).max(6);
    let mut out = format!("| {:label_width$} | mIoU |", "method");
    for n in &names {
        out.push_str(&format!(" {n} |"));
    }
    out.push('\n');
    out.push_str(&format!("|{}|-----:|", "-".repeat(label_width + 2)));
    for n in &names {
        out.push_str(&format!("{}:|", "-".repeat(n.len() + 1)));
    }
    out.push('\n');
    for (label, r) in rows {
        out.push_str(&format!(
            "| {label:label_width$} | {:4.1} |",
            100.0 * r.miou
        ));
        for (c, n) in r.scored.iter().zip(&names) {
            out.push_str(&format!(" {:>w$.1} |", 100.0 * r.iou[*c], w = n.len()));
        }
        out.push('\n');
    }
    out
}

fn summary_table(summary: &EvalSummary, config: &LabelConfig, sequences: &[String]) -> String {
    let r = &summary.report;
    let mut out = format!(
        "Official SemanticKITTI metric, sequences {}: {} frames, {} points ({} with valid ground truth)\n\n",
        sequences.join(","),
        summary.frames,
        summary.points,
        r.valid_points
    );
    out.push_str(&iou_table(&[("predictions".to_string(), r)], config));
    let ignored_pct = if r.valid_points > 0 {
        100.0 * r.predicted_ignored as f64 / r.valid_points as f64
    } else {
        0.0
    };
    out.push_str(&format!(
        "\nmIoU {:.3} %   accuracy {:.3} %\nvalid points predicted as an ignored class: {} ({:.2} %; false negatives for IoU, left out of accuracy)\n",
        100.0 * r.miou,
        100.0 * r.acc,
        r.predicted_ignored,
        ignored_pct
    ));
    out
}
