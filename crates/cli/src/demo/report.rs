//! The demo's report: the results table (Table III analogue) with the
//! paper's Table III beside it, the timing table (Table IV analogue),
//! figures and settings, as Markdown and JSON.

use p2net_kitti::LabelConfig;

use super::{ResultRow, Settings};

/// The paper's class order in Table III (the train-id order 1..19).
const PAPER_CLASSES: [&str; 19] = [
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
];

/// One row of the paper's Table III (SemanticKITTI 04-05, percent).
struct PaperRow {
    segmenter: &'static str,
    /// None: the segmenter alone; Some: + the P²Net trained on these scores.
    p2net_trained_on: Option<&'static str>,
    miou: f64,
    iou: [f64; 19],
}

/// The paper's Table III, as printed (mIoU and IoU per class, percent).
const PAPER_TABLE_III: [PaperRow; 6] = [
    PaperRow {
        segmenter: "pointnet",
        p2net_trained_on: None,
        miou: 10.5,
        iou: [
            30.7, 0.2, 0.0, 0.4, 0.7, 0.0, 0.0, 0.0, 40.6, 19.5, 26.6, 1.5, 28.0, 15.8, 16.7, 1.3,
            24.1, 1.0, 3.4,
        ],
    },
    PaperRow {
        segmenter: "pointnet",
        p2net_trained_on: Some("pointnet"),
        miou: 11.7,
        iou: [
            34.5, 0.3, 0.0, 0.0, 0.8, 0.0, 0.6, 0.0, 43.7, 20.3, 28.9, 1.0, 30.0, 19.8, 17.3, 1.5,
            29.5, 1.1, 4.4,
        ],
    },
    PaperRow {
        segmenter: "pointnet",
        p2net_trained_on: Some("pointnet2"),
        miou: 11.1,
        iou: [
            39.1, 0.2, 0.0, 0.3, 1.2, 0.1, 0.0, 0.0, 41.8, 22.4, 26.3, 0.9, 28.1, 14.6, 16.4, 1.4,
            22.1, 1.1, 5.2,
        ],
    },
    PaperRow {
        segmenter: "pointnet2",
        p2net_trained_on: None,
        miou: 10.8,
        iou: [
            20.3, 0.4, 0.2, 0.8, 0.8, 0.8, 5.4, 0.0, 37.2, 6.6, 24.6, 1.3, 37.7, 17.7, 20.8, 4.1,
            26.4, 4.8, 4.9,
        ],
    },
    PaperRow {
        segmenter: "pointnet2",
        p2net_trained_on: Some("pointnet"),
        miou: 12.3,
        iou: [
            16.1, 1.8, 0.5, 0.9, 1.0, 3.4, 4.6, 0.0, 43.2, 9.8, 29.4, 1.0, 42.6, 17.8, 21.7, 5.1,
            30.1, 5.3, 10.8,
        ],
    },
    PaperRow {
        segmenter: "pointnet2",
        p2net_trained_on: Some("pointnet2"),
        miou: 15.9,
        iou: [
            54.9, 0.2, 0.0, 1.3, 1.6, 1.7, 17.2, 0.0, 48.0, 13.4, 31.2, 1.3, 46.0, 22.2, 23.8, 6.2,
            33.3, 7.4, 7.9,
        ],
    },
];

/// The paper's name of a segmenter.
fn paper_name(seg: &str) -> &str {
    match seg {
        "pointnet" => "PointNet",
        "pointnet2" => "PointNet++",
        other => other,
    }
}

/// A Table III row's label: `PointNet`, `PointNet + P²Net (PointNet++)`.
fn row_label(seg: &str, trained_on: Option<&str>) -> String {
    match trained_on {
        None => paper_name(seg).to_string(),
        Some(t) => format!("{} + P²Net ({})", paper_name(seg), paper_name(t)),
    }
}

/// The report's line on the bench's `p2net_gpu` stage (`--device` other
/// than the CPU: P²Net's layers there), from the bench JSON's `device`;
/// `None` when the bench ran none.
fn device_description(device: &serde_json::Value) -> Option<String> {
    device.is_object().then(|| {
        format!(
            "\n`p2net_gpu` is {}: P²Net's layers on the device (features, head and softmax on the host), \
             as `refine --device`; refine total with it {:.1} ms; its labels equal the CPU's fp32 ones \
             on {:.2} % of the benched points.\n",
            device["precision"].as_str().unwrap_or("?"),
            device["refine_total"].as_f64().unwrap_or(f64::NAN),
            100.0 * device["agreement"].as_f64().unwrap_or(f64::NAN),
        )
    })
}

pub(super) struct Report<'a> {
    pub(super) config: &'a LabelConfig,
    pub(super) settings: &'a Settings,
    pub(super) rows: &'a [ResultRow],
    pub(super) bench: &'a serde_json::Value,
    pub(super) figures: &'a [String],
    pub(super) steps: &'a [(String, f64)],
}

impl Report<'_> {
    /// Bench stages in pipeline order (JSON objects come back sorted).
    fn timing_ms(&self) -> Vec<(String, f64)> {
        let stages = &self.bench["stages_ms"];
        ["load", "align", "nn", "features"]
            .iter()
            .map(|k| k.to_string())
            .chain(self.settings.segmenters.iter().cloned())
            .chain(
                [
                    "p2net",
                    "p2net_fast",
                    "p2net_gpu",
                    "refine_total_fp32",
                    "refine_total",
                    "total",
                ]
                .map(String::from),
            )
            .filter_map(|k| stages[&k].as_f64().map(|v| (k, v)))
            .collect()
    }

    pub(super) fn results_table(&self) -> String {
        // Class order as in the label config (JSON objects come back sorted).
        let names: Vec<String> = self
            .config
            .scored_classes()
            .into_iter()
            .map(|c| self.config.class_name(c))
            .collect();
        let mut t = String::from("| segmenter | method | P²Net trained on | mIoU | acc |");
        for n in &names {
            t.push_str(&format!(" {n} |"));
        }
        t.push_str("\n|---|---|---|---:|---:|");
        t.push_str(&"---:|".repeat(names.len()));
        t.push('\n');
        for r in self.rows {
            t.push_str(&format!(
                "| {} | {} | {} | **{:.1}** | {:.1} |",
                r.segmenter,
                r.method,
                r.p2net_trained_on.as_deref().unwrap_or(""),
                100.0 * r.miou,
                100.0 * r.acc
            ));
            for n in &names {
                let v = r.iou.get(n).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
                t.push_str(&format!(" {:.1} |", 100.0 * v));
            }
            t.push('\n');
        }
        t
    }

    pub(super) fn markdown(&self) -> String {
        let st = self.settings;
        let machine = &self.bench["machine"];
        let mut md = String::from("# p2net demo report\n\n");
        let frames = match (&st.dataset, st.frames) {
            (Some(ds), _) => {
                md.push_str(&format!(
                    "The data is **{}** (real, if that is a copy of SemanticKITTI): scans of each sequence with \
                     stride {}, {} per sequence, linked under `data/`.\n\n",
                    ds.root.display(),
                    ds.frame_stride,
                    ds.max_frames.map_or("all".to_string(), |n| format!("at most {n}"))
                ));
                ds.max_frames
                    .map_or("all".to_string(), |n| format!("at most {n}"))
            }
            (None, frames) => {
                md.push_str(
                    "Everything here is **simulated**: `p2net simulate` generated the sequences (ground truth \
                     included), so these numbers say how the method behaves on our simulator, not on SemanticKITTI.\n\n",
                );
                frames.unwrap_or_default().to_string()
            }
        };
        md.push_str(&format!(
            "## Results (Table III analogue)\n\nOfficial SemanticKITTI metric on the test sequences {} \
             ({} frames each), IoU in percent. `none` is the segmenter's own argmax; `temporal-vote` averages each \
             point's scores with its nearest neighbours' in the previous {} frames; `rangenet-knn` is RangeNet++'s kNN \
             post-processing (its defaults), `rangenet-knn-temporal` the same voting with the previous frames too; \
             `p2net` is the trained P²Net \
             (float32) trained on the scores named in the third column (the paper's cross-segmenter rows have the \
             other segmenter there); `p2net-fast` the same network with `--precision auto --skip auto`: {}.\n\n",
            st.test, frames, st.prev, self.fast_description()
        ));
        md.push_str(&self.results_table());
        if let Some(dir) = &st.external_scores {
            md.push_str(&format!(
                "\nThe segmenter `{}` is the scores in `{}` (an external segmenter: nothing here trained it). \
                 Read its README for what it is and what it was trained on; a refiner trained on the scores of \
                 frames the segmenter was trained on sees it more confident and more often right than on new \
                 frames (docs/strong-segmenters.md).\n",
                super::EXTERNAL,
                dir.display()
            ));
        } else {
            md.push_str(&self.paper_tables());
        }
        let timed_on = if st.simulated() {
            "a simulated 64-beam, 2048-step sequence".to_string()
        } else {
            format!("sequence {} of the dataset", st.bench_sequence)
        };
        md.push_str(&format!(
            "\n## Time per frame (Table IV analogue)\n\nMedian ms per frame on {timed_on} \
             ({} frames, {:.0} points per frame on average), machine: {} ({} threads). Segmenter times include running \
             the network on its point subset and giving every other point its nearest subset point's scores; P²Net \
             time is the network alone. Paper (GPU): PointNet 34.57, PointNet++ 2021.24, nearest neighbours 1039.79, \
             P²Net 1.27.\n\n| stage | ms per frame |\n|---|---:|\n",
            self.bench["frames"],
            self.bench["points_mean"].as_f64().unwrap_or(0.0),
            machine["cpu"].as_str().unwrap_or("unknown CPU"),
            machine["threads"],
        ));
        for (k, v) in self.timing_ms() {
            md.push_str(&format!("| {k} | {v:.1} |\n"));
        }
        let fast = &self.bench["fast"];
        if fast.is_object() {
            md.push_str(&format!(
                "\n`p2net_fast` is {} with skip rule {}; its labels equal the fp32 network's on {:.2} % of the \
                 benched points, {:.1} % of points skipped. `refine_total_fp32` is align + nn + features + \
                 network + argmax with fp32, the median over frames; `refine_total` the same with the fast \
                 setting{}.\n",
                fast["precision"].as_str().unwrap_or("?"),
                fast["skip_rule"],
                100.0 * fast["agreement"].as_f64().unwrap_or(f64::NAN),
                100.0 * fast["skipped_fraction"].as_f64().unwrap_or(f64::NAN),
                match fast["parts_ms"].as_object() {
                    Some(p) => format!(
                        ", which decides the skipped points first and searches the spatial neighbours \
                         and builds the features of the others only: `p2net_fast` ({:.1} ms) is the skip \
                         rule {:.1} + spatial neighbours {:.1} + features {:.1} + network {:.1} ms, and \
                         `refine_total` counts nn without its spatial part",
                        self.bench["stages_ms"]["p2net_fast"].as_f64().unwrap_or(f64::NAN),
                        p["skip_rule"].as_f64().unwrap_or(f64::NAN),
                        p["neighbours"].as_f64().unwrap_or(f64::NAN),
                        p["features"].as_f64().unwrap_or(f64::NAN),
                        p["network"].as_f64().unwrap_or(f64::NAN),
                    ),
                    None => String::new(),
                },
            ));
        }
        if let Some(line) = device_description(&self.bench["device"]) {
            md.push_str(&line);
        }
        md.push_str("\n## Figures\n\nPredictions at t-2, t-1 (moved into frame t with the poses) and t, the P²Net \
                     refinement, ground truth, right (green) / wrong (red) without and with P²Net, and the points P²Net \
                     changed (blue).\n\n");
        for f in self.figures {
            md.push_str(&format!("![{f}]({f})\n\n"));
        }
        let sensor = match (st.beams, st.azimuth_steps) {
            (Some(b), Some(a)) => {
                format!("Sensor for training and test data: {b} beams x {a} azimuth steps. ")
            }
            _ => String::new(),
        };
        md.push_str(&format!(
            "## Settings\n\n```json\n{}\n```\n\n{sensor}\
             {}P²Net: {}, {} points per step, \
             {} epochs, lr {} x 0.9^epoch. The paper's sizes are `p2net demo --paper`.\n\n## Wall time of each step\n\n\
             | step | s |\n|---|---:|\n",
            serde_json::to_string_pretty(st).unwrap_or_default(),
            if st.external_scores.is_some() {
                "The segmenter's scores are external. ".to_string()
            } else {
                format!(
                    "Base segmenters: width x{}, {} points per step, {} epochs{}. ",
                    st.base_width,
                    st.base_points,
                    st.base_epochs,
                    if st.oof {
                        "; the training sequences' scores are out-of-fold (`--oof`: each scored by a \
                         segmenter trained without it)"
                    } else {
                        ""
                    }
                )
            },
            if st.p2net_paper {
                "the paper's network (`p2net train --paper`)"
            } else if st.val.is_empty() {
                "the recommended refiner (`p2net train`'s defaults without validation: pool head, one hidden layer of 32, \
                 4 spatial neighbours)"
            } else {
                "the recommended refiner (`p2net train`'s defaults: pool-residual head, its correction weighted \
                 on the validation sequences, one hidden layer of 32, 4 spatial neighbours)"
            },
            st.p2net_points,
            st.p2net_epochs, st.p2net_lr
        ));
        for (k, v) in self.steps {
            md.push_str(&format!("| {k} | {v:.1} |\n"));
        }
        md
    }

    /// What `p2net-fast` ran as (from the bench, which loads it the same way).
    fn fast_description(&self) -> String {
        let fast = &self.bench["fast"];
        match fast["precision"].as_str() {
            Some(p) => format!(
                "{p} on this machine, {:.1} % of benched points skipped",
                100.0 * fast["skipped_fraction"].as_f64().unwrap_or(f64::NAN)
            ),
            None => "fp32 (no fast setting measured)".into(),
        }
    }

    pub(super) fn json(&self) -> serde_json::Value {
        let timing: serde_json::Map<String, serde_json::Value> = self
            .timing_ms()
            .into_iter()
            .map(|(k, v)| (k, v.into()))
            .collect();
        serde_json::json!({
            "results": self.rows,
            "timing_ms_per_frame": timing,
            "timing_machine": self.bench["machine"],
            "fast": self.bench["fast"],
            "device": self.bench["device"],
            "figures": self.figures,
            "settings": self.settings,
            "simulated": self.settings.simulated(),
            "dataset": self.settings.dataset.as_ref().map(|d| &d.root),
            "paper_table_iii": PAPER_TABLE_III.iter().map(|r| serde_json::json!({
                "segmenter": r.segmenter,
                "p2net_trained_on": r.p2net_trained_on,
                "miou": r.miou / 100.0,
                "iou": PAPER_CLASSES.iter().zip(r.iou).map(|(n, v)| (n.to_string(), (v / 100.0).into()))
                    .collect::<serde_json::Map<String, serde_json::Value>>(),
            })).collect::<Vec<_>>(),
        })
    }

    /// Our row for a Table III cell: the segmenter alone, or refined by the
    /// P²Net trained on `trained_on`'s scores (float32).
    fn our_row(&self, seg: &str, trained_on: Option<&str>) -> Option<&ResultRow> {
        self.rows.iter().find(|r| {
            r.segmenter == seg
                && match trained_on {
                    None => r.method == "none",
                    Some(t) => r.method == "p2net" && r.p2net_trained_on.as_deref() == Some(t),
                }
        })
    }

    /// The paper's Table III beside ours: mIoU as a 2 x 2 (scores of one
    /// segmenter x P²Net trained on one), then every class.
    fn paper_tables(&self) -> String {
        let segs = ["pointnet", "pointnet2"];
        let ours = |seg: &str, t: Option<&str>, class: Option<&str>| -> String {
            self.our_row(seg, t)
                .and_then(|r| match class {
                    None => Some(r.miou),
                    Some(c) => r.iou.get(c).and_then(|v| v.as_f64()),
                })
                .map_or("-".to_string(), |v| format!("{:.1}", 100.0 * v))
        };
        let mut md = String::from(
            "\n## Beside the paper's Table III\n\nmIoU in percent, ours (paper: SemanticKITTI 04-05, its own \
             full-size networks on a GPU). Rows: whose scores are refined; columns: the P²Net that refines them, by \
             the scores it was trained on. `-`: not run here (`--quick` runs PointNet only).\n\n\
             | scores of | alone | + P²Net (PointNet) | + P²Net (PointNet++) |\n|---|---:|---:|---:|\n",
        );
        for seg in segs {
            let cell = |t: Option<&str>| {
                let paper = PAPER_TABLE_III
                    .iter()
                    .find(|r| r.segmenter == seg && r.p2net_trained_on == t)
                    .map_or(f64::NAN, |r| r.miou);
                format!("{} ({paper:.1})", ours(seg, t, None))
            };
            md.push_str(&format!(
                "| {} | {} | {} | {} |\n",
                paper_name(seg),
                cell(None),
                cell(Some("pointnet")),
                cell(Some("pointnet2"))
            ));
        }
        md.push_str("\nPer class, IoU in percent: each paper row, then ours.\n\n| row | | mIoU |");
        for c in PAPER_CLASSES {
            md.push_str(&format!(" {c} |"));
        }
        md.push_str("\n|---|---|---:|");
        md.push_str(&"---:|".repeat(PAPER_CLASSES.len()));
        md.push('\n');
        for r in &PAPER_TABLE_III {
            let label = row_label(r.segmenter, r.p2net_trained_on);
            md.push_str(&format!("| {label} | paper | {:.1} |", r.miou));
            for v in r.iou {
                md.push_str(&format!(" {v:.1} |"));
            }
            md.push_str(&format!(
                "\n| {label} | ours | {} |",
                ours(r.segmenter, r.p2net_trained_on, None)
            ));
            for c in PAPER_CLASSES {
                md.push_str(&format!(
                    " {} |",
                    ours(r.segmenter, r.p2net_trained_on, Some(c))
                ));
            }
            md.push('\n');
        }
        md
    }
}

#[cfg(test)]
mod tests {
    use super::device_description;

    /// The bench's device stage becomes one line with its precision (the
    /// adapter's name in it), refine total and agreement; none without.
    #[test]
    fn device_line_names_the_adapter_and_the_agreement() {
        let device = serde_json::json!({
            "precision": "fp32 (gpu: llvmpipe (LLVM 15.0.6, 256 bits))",
            "agreement": 0.99949,
            "refine_total": 3728.75,
        });
        let line = device_description(&device).unwrap();
        assert!(
            line.contains("is fp32 (gpu: llvmpipe (LLVM 15.0.6, 256 bits)):"),
            "{line}"
        );
        assert!(line.contains("refine total with it 3728.8 ms"), "{line}");
        assert!(line.contains("on 99.95 % of the benched points"), "{line}");
        assert_eq!(device_description(&serde_json::Value::Null), None);
    }
}
