//! `p2net demo`: the paper in miniature on a simulated dataset.
//!
//! Every stage runs as the user would run it: this binary's own subcommands
//! in child processes, composing through the SemanticKITTI-layout files under
//! `--out`. A stage that finished is recorded in `--out/.done/`, so running
//! the demo again after an interruption continues where it stopped.

use crate::args;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use p2net_kitti::{Dataset, LabelConfig, atomic_write_bytes, parse_sequence_list};
use p2net_viz::BevView;
use serde::{Deserialize, Serialize};

use crate::render::{figure_image, load_figure_data};

#[derive(clap::Args)]
pub struct Args {
    /// Where everything goes: data/, scores/, runs/, refined/, figures/, report.md, report.json
    #[arg(long, value_name = "DIR", default_value = "demo-out")]
    out: PathBuf,
    /// PointNet only (no PointNet++), fewer frames and epochs
    #[arg(long)]
    quick: bool,
    /// The paper's sizes: 64 x 2048 sensor, paper epochs and points (hours on a CPU)
    #[arg(long)]
    paper: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frames per simulated sequence [default: 20, quick 12, paper 100]
    #[arg(long, value_name = "N", value_parser = args::int_in(1, p2net_sim::MAX_FRAMES))]
    frames: Option<usize>,
    /// Epochs of each base segmenter [default: 4, quick 3, paper 47]
    #[arg(long, value_name = "N", value_parser = args::count)]
    base_epochs: Option<usize>,
    /// Epochs of P²Net [default: 4, quick 4, paper 43]
    #[arg(long, value_name = "N", value_parser = args::count)]
    p2net_epochs: Option<usize>,
    /// Laser beams of the simulated sensor [default: 32, paper 64]
    #[arg(long, value_name = "N", value_parser = args::int_in(1, p2net_sim::MAX_BEAMS))]
    beams: Option<usize>,
    /// Azimuth steps of the simulated sensor [default: 1024, paper 2048]
    #[arg(long, value_name = "N", value_parser = args::int_in(p2net_sim::AZIMUTH_STEPS.0, p2net_sim::AZIMUTH_STEPS.1))]
    azimuth_steps: Option<usize>,
    /// Frames of the 64-beam timing sequence [default: 6, quick 4]
    #[arg(long, value_name = "N", value_parser = args::int_in(1, p2net_sim::MAX_FRAMES))]
    bench_frames: Option<usize>,
    /// cpu or cuda (a build with --features cuda)
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Every size the demo runs with; written to `settings.json` and the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Settings {
    seed: u64,
    train: String,
    val: String,
    test: String,
    frames: usize,
    beams: usize,
    azimuth_steps: usize,
    segmenters: Vec<String>,
    base_points: usize,
    base_epochs: usize,
    base_width: f64,
    pointnet2_levels: usize,
    pointnet2_npoint_scale: f64,
    p2net_points: usize,
    p2net_epochs: usize,
    p2net_lr: f64,
    /// Validate on every n-th frame of the validation sequence.
    val_stride: usize,
    prev: usize,
    bench_sequence: String,
    bench_frames: usize,
    device: String,
}

impl Settings {
    fn from_args(a: &Args) -> Settings {
        let (frames, base_epochs, p2net_epochs) = if a.paper {
            (100, 47, 43)
        } else if a.quick {
            (12, 3, 4)
        } else {
            (20, 4, 4)
        };
        let mut segmenters = vec!["pointnet".to_string()];
        if !a.quick {
            segmenters.push("pointnet2".into());
        }
        Settings {
            seed: a.seed,
            train: "00,01,02".into(),
            val: "08".into(),
            test: "04,05".into(),
            frames: a.frames.unwrap_or(frames),
            beams: a.beams.unwrap_or(if a.paper { 64 } else { 32 }),
            azimuth_steps: a.azimuth_steps.unwrap_or(if a.paper { 2048 } else { 1024 }),
            segmenters,
            base_points: if a.paper { 50_000 } else { 8192 },
            base_epochs: a.base_epochs.unwrap_or(base_epochs),
            base_width: if a.paper { 1.0 } else { 0.5 },
            pointnet2_levels: if a.paper { 4 } else { 2 },
            pointnet2_npoint_scale: if a.paper { 1.0 } else { 0.25 },
            p2net_points: if a.paper { 75_000 } else { 8192 },
            p2net_epochs: a.p2net_epochs.unwrap_or(p2net_epochs),
            p2net_lr: 0.01,
            val_stride: if a.paper { 1 } else { 2 },
            prev: 2,
            bench_sequence: "21".into(),
            bench_frames: a.bench_frames.unwrap_or(if a.quick { 4 } else { 6 }),
            device: a.device.clone(),
        }
    }

    fn all_sequences(&self) -> String {
        format!("{},{},{}", self.train, self.val, self.test)
    }
}

/// One row of the results table.
#[derive(Debug, Clone, Serialize)]
struct ResultRow {
    segmenter: String,
    method: String,
    miou: f64,
    acc: f64,
    iou: serde_json::Map<String, serde_json::Value>,
}

struct Demo {
    exe: PathBuf,
    out: PathBuf,
    step: usize,
    steps: usize,
    /// Wall time of each step run now (steps done earlier are not timed again).
    step_seconds: Vec<(String, f64)>,
}

impl Demo {
    fn path(&self, rel: &str) -> PathBuf {
        self.out.join(rel)
    }

    fn done_marker(&self, key: &str) -> PathBuf {
        self.out.join(".done").join(key)
    }

    /// Runs `p2net ARGS` as a child unless step `key` finished before; the
    /// child's stdout is returned (and saved, so that a skipped step still
    /// has its output).
    fn run(&mut self, key: &str, title: &str, args: &[String]) -> Result<String> {
        self.step += 1;
        let marker = self.done_marker(key);
        if let Ok(saved) = std::fs::read_to_string(&marker) {
            eprintln!(
                "[{}/{}] {title}: done before, skipped",
                self.step, self.steps
            );
            return Ok(saved);
        }
        eprintln!("[{}/{}] {title}", self.step, self.steps);
        eprintln!("      p2net {}", args.join(" "));
        let start = Instant::now();
        let out = Command::new(&self.exe)
            .args(args)
            .stdin(Stdio::null())
            .stderr(Stdio::inherit())
            .output()
            .with_context(|| format!("starting {}", self.exe.display()))?;
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        if !out.status.success() {
            eprint!("{stdout}");
            bail!(
                "step {:?} failed ({}); its error is printed above",
                title,
                out.status
            );
        }
        let secs = start.elapsed().as_secs_f64();
        eprintln!("      {secs:.1} s");
        self.step_seconds.push((title.to_string(), secs));
        atomic_write_bytes(&marker, stdout.as_bytes())?;
        Ok(stdout)
    }
}

fn s(v: impl ToString) -> String {
    v.to_string()
}

fn json(stdout: &str, what: &str) -> Result<serde_json::Value> {
    serde_json::from_str(stdout).with_context(|| format!("reading the JSON that {what} printed"))
}

pub fn run(args: Args) -> Result<()> {
    let total_start = Instant::now();
    let settings = Settings::from_args(&args);
    let out = args.out.clone();
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let settings_path = out.join("settings.json");
    if let Ok(text) = std::fs::read_to_string(&settings_path) {
        let old: Settings = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a demo settings file", settings_path.display()))?;
        if old != settings {
            bail!(
                "{} holds a demo run with other settings; use another --out (or delete it) to start afresh",
                out.display()
            );
        }
        eprintln!("continuing the demo in {}", out.display());
    }
    atomic_write_bytes(
        &settings_path,
        serde_json::to_string_pretty(&settings)?.as_bytes(),
    )?;
    eprintln!(
        "p2net demo: simulated SemanticKITTI-layout data, all stages on {}",
        settings.device
    );
    eprintln!("settings: {}", serde_json::to_string(&settings)?);

    let segs = settings.segmenters.clone();
    let methods = ["none", "temporal-vote", "p2net"];
    let mut demo = Demo {
        exe: std::env::current_exe().context("locating the p2net binary")?,
        out: out.clone(),
        step: 0,
        // simulate x2; per segmenter: train, predict, predict the timing
        // sequence, train P²Net, 3 refines, 3 evals; then the bench.
        steps: 2 + segs.len() * 10 + 1,
        step_seconds: Vec::new(),
    };
    let st = &settings;
    let data = demo.path("data");
    let d = |p: &PathBuf| p.display().to_string();

    demo.run(
        "simulate",
        "simulate train/val/test sequences",
        &[
            s("simulate"),
            s("--out"),
            d(&data),
            s("--sequences"),
            st.all_sequences(),
            s("--frames"),
            s(st.frames),
            s("--seed"),
            s(st.seed),
            s("--beams"),
            s(st.beams),
            s("--azimuth-steps"),
            s(st.azimuth_steps),
        ],
    )?;
    let bench_data = demo.path("bench-data");
    demo.run(
        "simulate-bench",
        "simulate a 64-beam sequence for timing",
        &[
            s("simulate"),
            s("--out"),
            d(&bench_data),
            s("--sequences"),
            st.bench_sequence.clone(),
            s("--frames"),
            s(st.bench_frames),
            s("--seed"),
            s(st.seed),
            s("--beams"),
            s(64),
            s("--azimuth-steps"),
            s(2048),
        ],
    )?;

    let mut rows: Vec<ResultRow> = Vec::new();
    for seg in &segs {
        let run_dir = demo.path(&format!("runs/{seg}"));
        let mut train_args = vec![
            s("train-base"),
            s("--arch"),
            seg.clone(),
            s("--dataset"),
            d(&data),
            s("--train"),
            st.train.clone(),
            s("--val"),
            st.val.clone(),
            s("--out"),
            d(&run_dir),
            s("--points"),
            s(st.base_points),
            s("--epochs"),
            s(st.base_epochs),
            s("--val-stride"),
            s(st.val_stride),
            s("--seed"),
            s(st.seed),
            s("--width"),
            s(st.base_width),
            s("--device"),
            st.device.clone(),
        ];
        if seg == "pointnet2" {
            train_args.extend([
                s("--levels"),
                s(st.pointnet2_levels),
                s("--npoint-scale"),
                s(st.pointnet2_npoint_scale),
            ]);
        }
        if run_dir.join("config.json").is_file() {
            train_args.push(s("--resume"));
        }
        demo.run(
            &format!("train-{seg}"),
            &format!("train {seg}"),
            &train_args,
        )?;

        let scores = demo.path(&format!("scores/{seg}"));
        demo.run(
            &format!("predict-{seg}"),
            &format!("{seg}: scores for every point of every sequence"),
            &[
                s("predict"),
                s("--model"),
                d(&run_dir),
                s("--dataset"),
                d(&data),
                s("--sequences"),
                st.all_sequences(),
                s("--out"),
                d(&scores),
                s("--device"),
                st.device.clone(),
            ],
        )?;
        let bench_scores = demo.path(&format!("bench-scores/{seg}"));
        demo.run(
            &format!("bench-predict-{seg}"),
            &format!("{seg}: scores of the 64-beam timing sequence"),
            &[
                s("predict"),
                s("--model"),
                d(&run_dir),
                s("--dataset"),
                d(&bench_data),
                s("--sequences"),
                st.bench_sequence.clone(),
                s("--out"),
                d(&bench_scores),
                s("--device"),
                st.device.clone(),
            ],
        )?;
        let p2net_run = demo.path(&format!("runs/p2net-{seg}"));
        let mut p2_args = vec![
            s("train"),
            s("--dataset"),
            d(&data),
            s("--scores"),
            d(&scores),
            s("--train"),
            st.train.clone(),
            s("--val"),
            st.val.clone(),
            s("--out"),
            d(&p2net_run),
            s("--prev"),
            s(st.prev),
            s("--points"),
            s(st.p2net_points),
            s("--epochs"),
            s(st.p2net_epochs),
            s("--lr"),
            s(st.p2net_lr),
            s("--val-stride"),
            s(st.val_stride),
            s("--seed"),
            s(st.seed),
            s("--device"),
            st.device.clone(),
        ];
        if p2net_run.join("config.json").is_file() {
            p2_args.push(s("--resume"));
        }
        demo.run(
            &format!("train-p2net-{seg}"),
            &format!("train P²Net on {seg} scores"),
            &p2_args,
        )?;

        for method in methods {
            let refined = demo.path(&format!("refined/{seg}/{method}"));
            let mut a = vec![
                s("refine"),
                s("--dataset"),
                d(&data),
                s("--scores"),
                d(&scores),
                s("--sequences"),
                st.test.clone(),
                s("--out"),
                d(&refined),
                s("--method"),
                s(method),
                s("--device"),
                st.device.clone(),
            ];
            if method == "p2net" {
                a.extend([s("--model"), d(&p2net_run)]);
            }
            demo.run(
                &format!("refine-{seg}-{method}"),
                &format!("{seg}: refine test sequences with {method}"),
                &a,
            )?;
            let evaluated = demo.run(
                &format!("eval-{seg}-{method}"),
                &format!("{seg} + {method}: official metric"),
                &[
                    s("eval"),
                    s("--json"),
                    s("--dataset"),
                    d(&data),
                    s("--predictions"),
                    d(&refined),
                    s("--sequences"),
                    st.test.clone(),
                ],
            )?;
            let v = json(&evaluated, "eval")?;
            rows.push(ResultRow {
                segmenter: seg.clone(),
                method: method.to_string(),
                miou: v["miou"].as_f64().unwrap_or(f64::NAN),
                acc: v["acc"].as_f64().unwrap_or(f64::NAN),
                iou: v["iou"].as_object().cloned().unwrap_or_default(),
            });
        }
    }
    let bench = demo.run(
        "bench",
        "time every stage per 64-beam frame",
        &[
            s("bench"),
            s("--dataset"),
            d(&bench_data),
            s("--sequence"),
            st.bench_sequence.clone(),
            s("--scores"),
            d(&demo.path(&format!("bench-scores/{}", segs[0]))),
            s("--model"),
            d(&demo.path(&format!("runs/p2net-{}", segs[0]))),
            s("--device"),
            st.device.clone(),
            s("--json"),
        ]
        .into_iter()
        .chain(
            segs.iter()
                .flat_map(|seg| [s("--segmenter"), d(&demo.path(&format!("runs/{seg}")))]),
        )
        .collect::<Vec<_>>(),
    )?;
    let bench = json(&bench, "bench")?;

    // Figures for one test frame per segmenter.
    let config = LabelConfig::semantic_kitti();
    let test_seq = parse_sequence_list(&st.test)?[0].clone();
    let frame = (st.frames / 2) as u32;
    let seq = Dataset::open(&data)?.sequence(&test_seq)?;
    let mut figures = Vec::new();
    for seg in &segs {
        let fig = load_figure_data(
            &seq,
            frame,
            Some(&demo.path(&format!("refined/{seg}/none"))),
            Some(&demo.path(&format!("refined/{seg}/p2net"))),
        )?;
        let view = BevView {
            center: [8.0, 0.0],
            half_extent_m: 28.0,
            pixels: 420,
        };
        let img = figure_image(&fig, &config, view, "p2net");
        let rel = format!("figures/{seg}_{test_seq}_{frame:06}.png");
        p2net_viz::write_png(&demo.path(&rel), &img)?;
        figures.push(rel);
    }

    let report = Report {
        config: &config,
        settings: st,
        rows: &rows,
        bench: &bench,
        figures: &figures,
        steps: &demo.step_seconds,
    };
    atomic_write_bytes(&demo.path("report.md"), report.markdown().as_bytes())?;
    atomic_write_bytes(
        &demo.path("report.json"),
        serde_json::to_string_pretty(&report.json())?.as_bytes(),
    )?;
    println!("{}", report.results_table());
    println!(
        "report: {}  ({} figures; {:.1} min in all)",
        demo.path("report.md").display(),
        figures.len(),
        total_start.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}

struct Report<'a> {
    config: &'a LabelConfig,
    settings: &'a Settings,
    rows: &'a [ResultRow],
    bench: &'a serde_json::Value,
    figures: &'a [String],
    steps: &'a [(String, f64)],
}

impl Report<'_> {
    /// Bench stages in pipeline order (JSON objects come back sorted).
    fn timing_ms(&self) -> Vec<(String, f64)> {
        let stages = &self.bench["stages_ms"];
        ["load", "align", "nn", "features"]
            .iter()
            .map(|k| k.to_string())
            .chain(self.settings.segmenters.iter().cloned())
            .chain(["p2net".to_string(), "total".to_string()])
            .filter_map(|k| stages[&k].as_f64().map(|v| (k, v)))
            .collect()
    }

    fn results_table(&self) -> String {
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

    fn markdown(&self) -> String {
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
             point's scores with its nearest neighbours' in the previous {} frames; `p2net` is the trained P²Net.\n\n",
            st.test, st.frames, st.prev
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

    fn json(&self) -> serde_json::Value {
        let timing: serde_json::Map<String, serde_json::Value> = self
            .timing_ms()
            .into_iter()
            .map(|(k, v)| (k, v.into()))
            .collect();
        serde_json::json!({
            "results": self.rows,
            "timing_ms_per_frame": timing,
            "timing_machine": self.bench["machine"],
            "figures": self.figures,
            "settings": self.settings,
            "simulated": true,
        })
    }
}
