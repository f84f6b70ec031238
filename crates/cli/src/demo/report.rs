//! The demo's report: the results table (Table III analogue), the timing
//! table (Table IV analogue), figures and settings, as Markdown and JSON.

use p2net_kitti::LabelConfig;

use super::{ResultRow, Settings};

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
        let mut t = String::from("| segmenter | method | mIoU | acc |");
        for n in &names {
            t.push_str(&format!(" {n} |"));
        }
        t.push_str("\n|---|---|---:|---:|");
        t.push_str(&"---:|".repeat(names.len()));
        t.push('\n');
        for r in self.rows {
            t.push_str(&format!(
                "| {} | {} | **{:.1}** | {:.1} |",
                r.segmenter,
                r.method,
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
        md.push_str(
            "Everything here is **simulated**: `p2net simulate` generated the sequences (ground truth \
             included), so these numbers say how the method behaves on our simulator, not on SemanticKITTI.\n\n",
        );
        md.push_str(&format!(
            "## Results (Table III analogue)\n\nOfficial SemanticKITTI metric on the test sequences {} \
             ({} frames each), IoU in percent. `none` is the segmenter's own argmax; `temporal-vote` averages each \
             point's scores with its nearest neighbours' in the previous {} frames; `p2net` is the trained P²Net \
             (float32); `p2net-fast` the same network with `--precision auto --skip auto`: {}.\n\n",
            st.test, st.frames, st.prev, self.fast_description()
        ));
        md.push_str(&self.results_table());
        md.push_str(&format!(
            "\n## Time per frame (Table IV analogue)\n\nMedian ms per frame on a simulated 64-beam, 2048-step sequence \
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
                 benched points, {:.1} % of points skipped. `refine_total` is align + nn + features + network + \
                 argmax with the fast setting (`refine_total_fp32`: with fp32), the median over frames.\n",
                fast["precision"].as_str().unwrap_or("?"),
                fast["skip_rule"],
                100.0 * fast["agreement"].as_f64().unwrap_or(f64::NAN),
                100.0 * fast["skipped_fraction"].as_f64().unwrap_or(f64::NAN),
            ));
        }
        md.push_str("\n## Figures\n\nPredictions at t-2, t-1 (moved into frame t with the poses) and t, the P²Net \
                     refinement, ground truth, right (green) / wrong (red) without and with P²Net, and the points P²Net \
                     changed (blue).\n\n");
        for f in self.figures {
            md.push_str(&format!("![{f}]({f})\n\n"));
        }
        md.push_str(&format!(
            "## Settings\n\n```json\n{}\n```\n\nSensor for training and test data: {} beams x {} azimuth steps. \
             Base segmenters: width x{}, {} points per step, {} epochs. P²Net: paper widths, {} points per step, \
             {} epochs, lr {} x 0.9^epoch. The paper's sizes are `p2net demo --paper`.\n\n## Wall time of each step\n\n\
             | step | s |\n|---|---:|\n",
            serde_json::to_string_pretty(st).unwrap_or_default(),
            st.beams, st.azimuth_steps, st.base_width, st.base_points, st.base_epochs, st.p2net_points,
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
            "figures": self.figures,
            "settings": self.settings,
            "simulated": true,
        })
    }
}
