//! `p2net demo`: the paper in miniature, on a simulated dataset or on an
//! existing SemanticKITTI-layout one (`--dataset`: `p2net info` checks it
//! first, then `p2net subset` links the frames the demo uses under `--out`).
//!
//! The demo is a list of named [`Step`]s ([`plan()`], `plan.rs`), each one of this
//! binary's own subcommands run in a child process as a user would run it,
//! composing through the SemanticKITTI-layout files under `--out`; one small
//! loop ([`run`]) runs them. A step that finished is recorded in
//! `--out/.done/KEY` with its stdout, so running the demo again after an
//! interruption continues where it stopped. To add a stage, add a step to
//! [`plan()`]; its stdout is available to the report under its key.

mod plan;
mod report;

use std::collections::BTreeMap;
use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use p2net_kitti::{Dataset, LabelConfig, atomic_write_bytes, parse_sequence_list};
use p2net_viz::BevView;
use serde::{Deserialize, Serialize};

use crate::args;
use crate::render::{figure_image, load_figure_data};
use plan::{METHODS, ablation_section, eval_key, plan};
use report::Report;

#[derive(clap::Args)]
pub struct Args {
    /// Where everything goes: data/, scores/, runs/, refined/, figures/, report.md, report.json
    #[arg(long, value_name = "DIR", default_value = "demo-out")]
    out: PathBuf,
    /// An existing dataset in SemanticKITTI layout instead of simulating
    /// one (the paper's split by default)
    #[arg(long, value_name = "DIR", conflicts_with_all = ["frames", "beams", "azimuth_steps"])]
    dataset: Option<PathBuf>,
    #[command(flatten)]
    poses: crate::poses::PosesArg,
    /// Training sequences [default: simulated 00-02; --dataset 00-03,06,07,09,10, the paper's]
    #[arg(long, value_name = "LIST")]
    train: Option<String>,
    /// Validation sequences [default: 08]
    #[arg(long, value_name = "LIST")]
    val: Option<String>,
    /// Test sequences [default: 04,05]
    #[arg(long, value_name = "LIST")]
    test: Option<String>,
    /// With --dataset: use every S-th scan of each sequence (the previous
    /// frame is then S scans back) [default: 1]
    #[arg(long, value_name = "S", requires = "dataset", value_parser = args::count)]
    frame_stride: Option<usize>,
    /// With --dataset: at most N scans per sequence [default: 20, quick 12, paper all]
    #[arg(long, value_name = "N", requires = "dataset", value_parser = args::count)]
    max_frames: Option<usize>,
    /// With --dataset: an external segmenter's scores (SCORES/sequences/XX/
    /// scores/NNNNNN.npy, e.g. a strong pretrained one) refined instead of
    /// training PointNet and PointNet++ (docs/strong-segmenters.md);
    /// `--val ""` trains P²Net without validation
    #[arg(long, value_name = "DIR", requires = "dataset", conflicts_with_all = ["quick", "base_epochs"])]
    scores: Option<PathBuf>,
    /// Out-of-fold scores for P²Net's training: each base segmenter is also
    /// trained once without each training sequence, and each sequence is
    /// scored by a segmenter that did not train on it
    #[arg(long, conflicts_with = "scores")]
    oof: bool,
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
    /// Epochs of P²Net [default: 3, quick 4, paper 43]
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
    /// cpu, cuda (a build with --features cuda) or gpu (burn wgpu: a build with --features gpu)
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Every size the demo runs with; written to `settings.json` and the report.
/// The simulator's sizes are absent with `--dataset`, the dataset's with
/// simulated data (so that a `settings.json` written before `--dataset`
/// existed still reads as the same settings).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Settings {
    seed: u64,
    train: String,
    val: String,
    test: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dataset: Option<DatasetSettings>,
    /// `--scores`: the external segmenter's scores, refined as the
    /// segmenter [`EXTERNAL`] (no base segmenter is trained).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    external_scores: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    frames: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    beams: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    azimuth_steps: Option<usize>,
    segmenters: Vec<String>,
    base_points: usize,
    base_epochs: usize,
    base_width: f64,
    pointnet2_levels: usize,
    pointnet2_npoint_scale: f64,
    p2net_points: usize,
    p2net_epochs: usize,
    p2net_lr: f64,
    /// P²Net is the paper's network (`p2net train --paper`; `--paper`),
    /// not the recommended refiner (`p2net train`'s defaults).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    p2net_paper: bool,
    /// `--oof`: the training sequences' scores are out-of-fold.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    oof: bool,
    /// Validate on every n-th frame of the validation sequence.
    val_stride: usize,
    prev: usize,
    bench_sequence: String,
    bench_frames: usize,
    device: String,
    /// `--poses`: `odometry` (estimated by a step of its own), or a file
    /// or directory (canonical); every step that reads poses gets it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    poses: Option<String>,
}

/// With `--dataset`: where the data is and which of its frames are used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct DatasetSettings {
    root: PathBuf,
    frame_stride: usize,
    max_frames: Option<usize>,
}

/// The paper's split of SemanticKITTI (its Table III is on 04-05).
const PAPER_SPLIT: [&str; 3] = ["00-03,06,07,09,10", "08", "04,05"];
/// The simulated demo's split.
const SIMULATED_SPLIT: [&str; 3] = ["00,01,02", "08", "04,05"];
/// The segmenter's name for `--scores`.
pub(crate) const EXTERNAL: &str = "external";

impl Settings {
    fn from_args(a: &Args) -> Result<Settings> {
        let (frames, base_epochs, p2net_epochs) = if a.paper {
            (100, 47, 43)
        } else if a.quick {
            (12, 3, 4)
        } else {
            // P²Net 3 epochs: in the default run both P²Nets' validation
            // mIoU peaked at epoch 2 (of 0..3), so a fourth epoch changed
            // no result and cost ~45 s of the demo.
            (20, 4, 3)
        };
        let mut segmenters = vec!["pointnet".to_string()];
        if !a.quick {
            segmenters.push("pointnet2".into());
        }
        let external_scores = match &a.scores {
            Some(dir) => {
                segmenters = vec![EXTERNAL.to_string()];
                Some(
                    std::fs::canonicalize(dir)
                        .with_context(|| format!("--scores {}", dir.display()))?,
                )
            }
            None => None,
        };
        let dataset = match &a.dataset {
            // Canonical, so that the links of `p2net subset` and the
            // settings mean the same from anywhere.
            Some(root) => Some(DatasetSettings {
                root: std::fs::canonicalize(root)
                    .with_context(|| format!("--dataset {}", root.display()))?,
                frame_stride: a.frame_stride.unwrap_or(1),
                max_frames: a.max_frames.or((!a.paper).then_some(frames)),
            }),
            None => None,
        };
        let simulated = dataset.is_none();
        let split = if simulated {
            SIMULATED_SPLIT
        } else {
            PAPER_SPLIT
        };
        // Canonical lists ("00-03" -> "00,01,02,03"), checked before any work;
        // no validation sequences only for an external segmenter's scores
        // (a base segmenter is trained with validation).
        let list = |given: &Option<String>, default: &str| -> Result<String> {
            Ok(parse_sequence_list(given.as_deref().unwrap_or(default))?.join(","))
        };
        let val = match &a.val {
            Some(v) if v.trim().is_empty() && external_scores.is_some() => String::new(),
            _ => list(&a.val, split[1])?,
        };
        let test = list(&a.test, split[2])?;
        Ok(Settings {
            seed: a.seed,
            train: list(&a.train, split[0])?,
            val,
            bench_sequence: if simulated {
                "21".into()
            } else {
                test.split(',').next().unwrap_or_default().to_string()
            },
            test,
            dataset,
            external_scores,
            frames: simulated.then(|| a.frames.unwrap_or(frames)),
            beams: simulated.then(|| a.beams.unwrap_or(if a.paper { 64 } else { 32 })),
            azimuth_steps: simulated
                .then(|| a.azimuth_steps.unwrap_or(if a.paper { 2048 } else { 1024 })),
            segmenters,
            base_points: if a.paper { 50_000 } else { 8192 },
            base_epochs: a.base_epochs.unwrap_or(base_epochs),
            base_width: if a.paper { 1.0 } else { 0.5 },
            pointnet2_levels: if a.paper { 4 } else { 2 },
            pointnet2_npoint_scale: if a.paper { 1.0 } else { 0.25 },
            p2net_points: if a.paper { 75_000 } else { 8192 },
            p2net_epochs: a.p2net_epochs.unwrap_or(p2net_epochs),
            p2net_lr: 0.01,
            p2net_paper: a.paper,
            oof: a.oof,
            val_stride: if a.paper { 1 } else { 2 },
            prev: 2,
            bench_frames: a.bench_frames.unwrap_or(if a.quick { 4 } else { 6 }),
            device: a.device.clone(),
            poses: match a.poses.poses.as_deref() {
                None => None,
                Some("odometry") => Some("odometry".into()),
                Some(path) => Some(
                    std::fs::canonicalize(path)
                        .with_context(|| format!("--poses {path}"))?
                        .display()
                        .to_string(),
                ),
            },
        })
    }

    /// Train, validation and test sequences, each once (the lists are
    /// canonical, checked in [`Settings::from_args`]).
    fn all_sequences(&self) -> String {
        let lists = [&self.train, &self.val, &self.test];
        let given: Vec<&str> = lists
            .iter()
            .map(|l| l.as_str())
            .filter(|l| !l.is_empty())
            .collect();
        parse_sequence_list(&given.join(","))
            .map(|ids| ids.join(","))
            .unwrap_or_default()
    }

    /// Whether the segmenter is `--scores` (nothing to train or time).
    pub(crate) fn is_external(&self, seg: &str) -> bool {
        seg == EXTERNAL && self.external_scores.is_some()
    }

    pub(crate) fn simulated(&self) -> bool {
        self.dataset.is_none()
    }
}

/// One row of the results table.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct ResultRow {
    segmenter: String,
    method: String,
    /// P²Net rows: the segmenter whose scores trained that P²Net (the
    /// paper's cross-segmenter rows have the other one).
    #[serde(skip_serializing_if = "Option::is_none")]
    p2net_trained_on: Option<String>,
    miou: f64,
    acc: f64,
    iou: serde_json::Map<String, serde_json::Value>,
}

/// One stage of the demo: `p2net COMMAND ARGS`, its stdout kept under `key`.
/// (`p2net ablate` runs its steps the same way.)
pub(crate) struct Step {
    /// Names the step's `.done/` marker and its output for the report.
    key: String,
    title: String,
    args: Vec<String>,
    /// A training run directory: a run an earlier demo started there is
    /// continued with `--resume`.
    resumes: Option<PathBuf>,
}

impl Step {
    pub(crate) fn new(key: impl Into<String>, title: impl Into<String>, command: &str) -> Step {
        Step {
            key: key.into(),
            title: title.into(),
            args: vec![command.to_string()],
            resumes: None,
        }
    }

    pub(crate) fn arg(mut self, flag: &str, value: impl Display) -> Step {
        self.args.push(flag.to_string());
        self.args.push(value.to_string());
        self
    }

    /// Whether the step's command reads poses (takes `--poses`).
    pub(crate) fn reads_poses(&self) -> bool {
        matches!(
            self.args[0].as_str(),
            "refine" | "train" | "distill" | "calibrate" | "bench" | "ablate"
        )
    }

    pub(crate) fn push_arg(&mut self, flag: &str, value: &str) {
        self.args.push(flag.to_string());
        self.args.push(value.to_string());
    }

    pub(crate) fn switch(mut self, flag: &str) -> Step {
        self.args.push(flag.to_string());
        self
    }

    /// Further arguments as they are (e.g. a variant's flags).
    pub(crate) fn args(mut self, args: impl IntoIterator<Item = String>) -> Step {
        self.args.extend(args);
        self
    }

    pub(crate) fn resumes(mut self, run_dir: &Path) -> Step {
        self.resumes = Some(run_dir.to_path_buf());
        self
    }

    /// The arguments as run now: `--resume` added where a run was started.
    pub(crate) fn command_line(&self) -> Vec<String> {
        let mut args = self.args.clone();
        if let Some(run) = &self.resumes
            && run.join("config.json").is_file()
        {
            args.push("--resume".into());
        }
        args
    }
}

/// Where the demo's files go under `--out` (and `--scores`, read in place).
struct Paths {
    out: PathBuf,
    external_scores: Option<PathBuf>,
}

impl Paths {
    fn at(&self, rel: &str) -> PathBuf {
        self.out.join(rel)
    }
    fn data(&self) -> PathBuf {
        self.at("data")
    }
    fn bench_data(&self) -> PathBuf {
        self.at("bench-data")
    }
    fn run(&self, name: &str) -> PathBuf {
        self.at(&format!("runs/{name}"))
    }
    fn scores(&self, seg: &str) -> PathBuf {
        match &self.external_scores {
            Some(dir) if seg == EXTERNAL => dir.clone(),
            _ => self.at(&format!("scores/{seg}")),
        }
    }
    fn bench_scores(&self, seg: &str) -> PathBuf {
        self.at(&format!("bench-scores/{seg}"))
    }
    fn refined(&self, seg: &str, method: &str) -> PathBuf {
        self.at(&format!("refined/{seg}/{method}"))
    }
}

/// What running the steps gave: each step's stdout by key, and the wall
/// time of the steps run now (steps done earlier are not timed again).
#[derive(Default)]
struct Outputs {
    stdout: BTreeMap<String, String>,
    seconds: Vec<(String, f64)>,
}

impl Outputs {
    fn json(&self, key: &str) -> Result<serde_json::Value> {
        let text = self
            .stdout
            .get(key)
            .with_context(|| format!("no output of demo step {key}"))?;
        serde_json::from_str(text)
            .with_context(|| format!("reading the JSON that step {key} printed"))
    }
}

/// Runs `p2net ARGS` as a child unless the step finished before; its
/// stdout is returned (and saved, so that a skipped step still has it).
pub(crate) fn run_step(
    exe: &Path,
    out: &Path,
    step: &Step,
    number: usize,
    of: usize,
) -> Result<(String, Option<f64>)> {
    let marker = out.join(".done").join(&step.key);
    let title = &step.title;
    if let Ok(saved) = std::fs::read_to_string(&marker) {
        eprintln!("[{number}/{of}] {title}: done before, skipped");
        return Ok((saved, None));
    }
    let args = step.command_line();
    eprintln!("[{number}/{of}] {title}");
    eprintln!("      p2net {}", args.join(" "));
    let start = Instant::now();
    let child = Command::new(exe)
        .args(&args)
        .stdin(Stdio::null())
        .stderr(Stdio::inherit())
        .output()
        .with_context(|| format!("starting {}", exe.display()))?;
    let stdout = String::from_utf8_lossy(&child.stdout).to_string();
    if !child.status.success() {
        eprint!("{stdout}");
        bail!(
            "step {title:?} failed ({}); its error is printed above",
            child.status
        );
    }
    let secs = start.elapsed().as_secs_f64();
    eprintln!("      {secs:.1} s");
    atomic_write_bytes(&marker, stdout.as_bytes())?;
    Ok((stdout, Some(secs)))
}

/// Refuses an `--out` that holds a run (of the demo, or of `p2net ablate`)
/// with other settings, then records these.
pub(crate) fn claim_out_dir<S>(out: &Path, settings: &S) -> Result<()>
where
    S: Serialize + serde::de::DeserializeOwned + PartialEq,
{
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let settings_path = out.join("settings.json");
    if let Ok(text) = std::fs::read_to_string(&settings_path) {
        let old: S = serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not a settings file of this command",
                settings_path.display()
            )
        })?;
        if &old != settings {
            bail!(
                "{} holds a run with other settings; use another --out (or delete it) to start afresh",
                out.display()
            );
        }
        eprintln!("continuing in {}", out.display());
    }
    atomic_write_bytes(
        &settings_path,
        serde_json::to_string_pretty(settings)?.as_bytes(),
    )?;
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let total_start = Instant::now();
    let st = Settings::from_args(&args)?;
    let paths = Paths {
        out: args.out.clone(),
        external_scores: st.external_scores.clone(),
    };
    claim_out_dir(&paths.out, &st)?;
    match &st.dataset {
        None => eprintln!(
            "p2net demo: simulated SemanticKITTI-layout data, all stages on {}",
            st.device
        ),
        Some(ds) => eprintln!(
            "p2net demo: the dataset {}, all stages on {}",
            ds.root.display(),
            st.device
        ),
    }
    eprintln!("settings: {}", serde_json::to_string(&st)?);

    let exe = std::env::current_exe().context("locating the p2net binary")?;
    let steps = plan(&st, &paths);
    let mut outputs = Outputs::default();
    for (i, step) in steps.iter().enumerate() {
        let (stdout, secs) = run_step(&exe, &paths.out, step, i + 1, steps.len())?;
        if let Some(secs) = secs {
            outputs.seconds.push((step.title.clone(), secs));
        }
        outputs.stdout.insert(step.key.clone(), stdout);
    }

    let mut rows = Vec::new();
    for seg in &st.segmenters {
        let cross = st.segmenters.iter().filter(|o| *o != seg);
        let runs = METHODS
            .iter()
            .map(|m| (*m, m.starts_with("p2net").then_some(seg.as_str())))
            .chain(cross.map(|o| ("p2net", Some(o.as_str()))));
        for (method, trained_on) in runs {
            let v = outputs.json(&eval_key(seg, method, trained_on))?;
            rows.push(ResultRow {
                segmenter: seg.clone(),
                method: method.to_string(),
                p2net_trained_on: trained_on.map(String::from),
                miou: v["miou"].as_f64().unwrap_or(f64::NAN),
                acc: v["acc"].as_f64().unwrap_or(f64::NAN),
                iou: v["iou"].as_object().cloned().unwrap_or_default(),
            });
        }
    }
    let bench = outputs.json("bench")?;
    let config = LabelConfig::semantic_kitti();
    let figures = write_figures(&st, &paths, &config)?;

    let report = Report {
        config: &config,
        settings: &st,
        rows: &rows,
        bench: &bench,
        figures: &figures,
        steps: &outputs.seconds,
    };
    let markdown =
        report.markdown() + &ablation_section(&paths, &st.segmenters[0], st.simulated())?;
    let mut json = report.json();
    json["ablation"] = outputs.json("ablate")?;
    atomic_write_bytes(&paths.at("report.md"), markdown.as_bytes())?;
    atomic_write_bytes(
        &paths.at("report.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    println!("{}", report.results_table());
    println!(
        "report: {}  ({} figures; {:.1} min in all)",
        paths.at("report.md").display(),
        figures.len(),
        total_start.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}

/// One figure per segmenter of the middle frame of the first test sequence;
/// returns their paths relative to `--out`.
fn write_figures(st: &Settings, p: &Paths, config: &LabelConfig) -> Result<Vec<String>> {
    let test_seq = parse_sequence_list(&st.test)?[0].clone();
    let seq = Dataset::open(p.data())?.sequence(&test_seq)?;
    let frame = seq.frames[seq.frames.len() / 2];
    let mut figures = Vec::new();
    for seg in &st.segmenters {
        let fig = load_figure_data(
            &seq,
            frame,
            Some(&p.refined(seg, "none")),
            Some(&p.refined(seg, "p2net")),
        )?;
        let view = BevView {
            center: [8.0, 0.0],
            half_extent_m: 28.0,
            pixels: 420,
        };
        let img = figure_image(&fig, config, view, "p2net");
        let rel = format!("figures/{seg}_{test_seq}_{frame:06}.png");
        p2net_viz::write_png(&p.at(&rel), &img)?;
        figures.push(rel);
    }
    Ok(figures)
}
