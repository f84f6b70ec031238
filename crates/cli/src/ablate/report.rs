//! `ablation.md` and the plot of mIoU against K.

use super::{Row, Settings, TIMING};

/// The plot of mIoU against K, where at least two rows have the paper's
/// feature with different K.
pub const PLOT_FILE: &str = "ablation-prev.png";

/// mIoU against K of the rows with the paper's feature (one neighbour per
/// previous frame, no spatial), the baselines as dashed levels; `None`
/// with fewer than two such K.
pub(super) fn plot_against_k(rows: &[Row]) -> Option<image::RgbImage> {
    let curve: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r.neighbours == Some(1) && r.spatial == Some(0))
        .filter_map(|r| r.prev.map(|k| (k as f64, r.miou)))
        .collect();
    let mut ks: Vec<u64> = curve.iter().map(|p| p.0 as u64).collect();
    ks.sort_unstable();
    ks.dedup();
    if ks.len() < 2 {
        return None;
    }
    let mut series = vec![p2net_viz::Series {
        name: "P2Net (paper feature)".into(),
        points: curve,
        horizontal: false,
    }];
    for r in rows.iter().filter(|r| r.prev.is_none()) {
        series.push(p2net_viz::Series {
            name: r.name.clone(),
            points: vec![(0.0, r.miou)],
            horizontal: true,
        });
    }
    Some(p2net_viz::line_plot(
        "mIoU against previous frames K (test sequences)",
        "K previous frames",
        "mIoU %",
        &series,
    ))
}

/// `ablation.md`: one table, mIoU and IoU in percent.
pub(super) fn markdown(rows: &[Row], st: &Settings, machine: &str) -> String {
    let paper = rows.iter().find(|r| r.name == "paper").map(|r| r.miou);
    let mut out = String::from("# P²Net ablation\n\n");
    out.push_str(&format!(
        "Test sequences {} (official metric), trained on {} (validation {}), {} epochs, {} points per step, lr {} x {}^epoch, seed {}, hidden {:?}; data {}, scores {}.\n\n",
        st.test, st.train, if st.val.is_empty() { "none" } else { &st.val }, st.epochs, st.points, st.lr, st.lr_decay, st.seed, st.hidden, st.dataset, st.scores
    ));
    out.push_str(&format!("Time: {TIMING}. Machine: {machine}.\n\n"));
    if plot_against_k(rows).is_some() {
        out.push_str(&format!("![mIoU against K]({PLOT_FILE})\n\n"));
    }
    let classes: Vec<String> = rows
        .first()
        .map(|r| r.iou.keys().cloned().collect())
        .unwrap_or_default();
    out.push_str("| name | flags | mIoU | vs paper | ms/frame | params |");
    for c in &classes {
        out.push_str(&format!(" {c} |"));
    }
    out.push_str("\n|---|---|---:|---:|---:|---:|");
    out.push_str(&"---:|".repeat(classes.len()));
    out.push('\n');
    for r in rows {
        let delta = match paper {
            Some(p) if r.name != "paper" => format!("{:+.2}", 100.0 * (r.miou - p)),
            _ => String::new(),
        };
        out.push_str(&format!(
            "| {} | {} | {:.2} | {delta} | {:.1} | {} |",
            r.name,
            if r.flags.is_empty() {
                "(defaults)"
            } else {
                &r.flags
            },
            100.0 * r.miou,
            r.ms_per_frame,
            r.params
        ));
        for c in &classes {
            let v = r.iou.get(c).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
            out.push_str(&format!(" {:.1} |", 100.0 * v));
        }
        out.push('\n');
    }
    out
}
