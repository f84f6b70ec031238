//! `p2net demo`: the paper in miniature, on a simulated dataset or on an
//! existing SemanticKITTI-layout one (`--dataset`: `p2net info` checks it
//! first, then `p2net subset` links the frames the demo uses under `--out`).
//!
//! The demo is a list of named [`Step`]s ([`plan`]), each one of this
//! binary's own subcommands run in a child process as a user would run it,
//! composing through the SemanticKITTI-layout files under `--out`; one small
//! loop ([`run`]) runs them. A step that finished is recorded in
//! `--out/.done/KEY` with its stdout, so running the demo again after an
//! interruption continues where it stopped. To add a stage, add a step to
//! [`plan`]; its stdout is available to the report under its key.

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
    /// Validate on every n-th frame of the validation sequence.
    val_stride: usize,
    prev: usize,
    bench_sequence: String,
    bench_frames: usize,
    device: String,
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

impl Settings {
    fn from_args(a: &Args) -> Result<Settings> {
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
        // Canonical lists ("00-03" -> "00,01,02,03"), checked before any work.
        let list = |given: &Option<String>, default: &str| -> Result<String> {
            Ok(parse_sequence_list(given.as_deref().unwrap_or(default))?.join(","))
        };
        let test = list(&a.test, split[2])?;
        Ok(Settings {
            seed: a.seed,
            train: list(&a.train, split[0])?,
            val: list(&a.val, split[1])?,
            bench_sequence: if simulated {
                "21".into()
            } else {
                test.split(',').next().unwrap_or_default().to_string()
            },
            test,
            dataset,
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
            val_stride: if a.paper { 1 } else { 2 },
            prev: 2,
            bench_frames: a.bench_frames.unwrap_or(if a.quick { 4 } else { 6 }),
            device: a.device.clone(),
        })
    }

    /// Train, validation and test sequences, each once.
    fn all_sequences(&self) -> String {
        parse_sequence_list(&format!("{},{},{}", self.train, self.val, self.test))
            .map(|ids| ids.join(","))
            .unwrap_or_default()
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

/// The methods every segmenter's scores are refined with; `p2net-fast` is
/// P²Net with `--precision auto --skip auto` (AMX int8 or bf16 where the
/// CPU has it, settled points skipped by the calibrated rule).
const METHODS: [&str; 4] = ["none", "temporal-vote", "p2net", "p2net-fast"];

/// `p2net refine` flags of a demo method.
fn method_flags(method: &str) -> &'static [&'static str] {
    match method {
        "none" => &["--method", "none"],
        "temporal-vote" => &["--method", "temporal-vote"],
        "p2net" => &["--method", "p2net"],
        _ => &["--method", "p2net", "--precision", "auto", "--skip", "auto"],
    }
}

/// Where the demo's files go under `--out`.
struct Paths {
    out: PathBuf,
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
        self.at(&format!("scores/{seg}"))
    }
    fn bench_scores(&self, seg: &str) -> PathBuf {
        self.at(&format!("bench-scores/{seg}"))
    }
    fn refined(&self, seg: &str, method: &str) -> PathBuf {
        self.at(&format!("refined/{seg}/{method}"))
    }
}

/// Every step of the demo, in order.
fn plan(st: &Settings, p: &Paths) -> Vec<Step> {
    let mut steps = match &st.dataset {
        None => simulate_steps(st, p),
        Some(ds) => dataset_steps(st, ds, p),
    };
    for seg in &st.segmenters {
        steps.extend(segmenter_steps(st, p, seg));
    }
    steps.extend(cross_steps(st, p));
    steps.push(bench_step(st, p));
    steps.push(ablation_step(st, p));
    steps
}

/// The variants the demo's ablation trains (besides `paper` and the
/// baselines, which `p2net ablate` always has).
const ABLATION_VARIANTS: &str = "prev1,prev3,neighbours3,spatial8";
/// Its hidden widths: a small network, so that the study fits in the
/// demo's time (the same for every variant).
const ABLATION_HIDDEN: &str = "128,256,128";

/// `p2net ablate` on the first segmenter's scores with a small budget:
/// half the demo's P²Net epochs, small hidden widths.
fn ablation_step(st: &Settings, p: &Paths) -> Step {
    let seg = &st.segmenters[0];
    Step::new(
        "ablate",
        format!("ablation of P²Net variants on {seg} scores (small budget)"),
        "ablate",
    )
    .arg("--dataset", p.data().display())
    .arg("--scores", p.scores(seg).display())
    .arg("--train", &st.train)
    .arg("--val", &st.val)
    .arg("--test", &st.test)
    .arg("--out", p.at("ablation").display())
    .arg("--variants", ABLATION_VARIANTS)
    .arg("--epochs", st.p2net_epochs.div_ceil(2))
    .arg("--points", st.p2net_points)
    .arg("--lr", st.p2net_lr)
    .arg("--seed", st.seed)
    .arg("--hidden", ABLATION_HIDDEN)
    .arg("--val-stride", st.val_stride)
    .arg("--bench-frames", 3)
    .arg("--device", &st.device)
    .switch("--json")
}

/// The report's ablation section: `ablation/ablation.md` under a
/// subheading, its plot linked from the report's directory.
fn ablation_section(p: &Paths, seg: &str) -> Result<String> {
    let md = std::fs::read_to_string(p.at("ablation/ablation.md"))
        .context("reading the ablation's table")?;
    let body = md.split_once('\n').map_or("", |(_, rest)| rest);
    Ok(format!(
        "\n## Ablation: P²Net variants on {seg} scores (simulated data, small budget)\n\n\
         `p2net ablate` with `--hidden {ABLATION_HIDDEN}` and half the epochs above, so its \
         `paper` row is not the P²Net row of Table III.\n{}",
        body.replace("](ablation-prev.png)", "](ablation/ablation-prev.png)")
    ))
}

/// `p2net info` first: a problem in the dataset stops the demo here,
/// before any training, with the file named. Then the frames the demo uses
/// are linked under `data/`, so that every later step is the same as on
/// simulated data.
fn dataset_steps(st: &Settings, ds: &DatasetSettings, p: &Paths) -> Vec<Step> {
    let mut subset = Step::new(
        "subset",
        format!(
            "link the scans used (stride {}, at most {} per sequence)",
            ds.frame_stride,
            ds.max_frames.map_or("all".to_string(), |n| n.to_string())
        ),
        "subset",
    )
    .arg("--dataset", ds.root.display())
    .arg("--sequences", st.all_sequences())
    .arg("--out", p.data().display())
    .arg("--frame-stride", ds.frame_stride)
    .switch("--json");
    if let Some(n) = ds.max_frames {
        subset = subset.arg("--max-frames", n);
    }
    vec![
        Step::new("info", "check the dataset (p2net info)", "info")
            .arg("--dataset", ds.root.display())
            .arg("--sequences", st.all_sequences()),
        subset,
    ]
}

fn simulate_steps(st: &Settings, p: &Paths) -> Vec<Step> {
    vec![
        Step::new("simulate", "simulate train/val/test sequences", "simulate")
            .arg("--out", p.data().display())
            .arg("--sequences", st.all_sequences())
            .arg("--frames", st.frames.unwrap_or_default())
            .arg("--seed", st.seed)
            .arg("--beams", st.beams.unwrap_or_default())
            .arg("--azimuth-steps", st.azimuth_steps.unwrap_or_default()),
        Step::new(
            "simulate-bench",
            "simulate a 64-beam sequence for timing",
            "simulate",
        )
        .arg("--out", p.bench_data().display())
        .arg("--sequences", &st.bench_sequence)
        .arg("--frames", st.bench_frames)
        .arg("--seed", st.seed)
        .arg("--beams", 64)
        .arg("--azimuth-steps", 2048),
    ]
}

/// Train a segmenter, score every sequence with it, train P²Net on its
/// scores, refine the test sequences with every method and evaluate.
fn segmenter_steps(st: &Settings, p: &Paths, seg: &str) -> Vec<Step> {
    let run_dir = p.run(seg);
    let mut train = Step::new(format!("train-{seg}"), format!("train {seg}"), "train-base")
        .arg("--arch", seg)
        .arg("--dataset", p.data().display())
        .arg("--train", &st.train)
        .arg("--val", &st.val)
        .arg("--out", run_dir.display())
        .arg("--points", st.base_points)
        .arg("--epochs", st.base_epochs)
        .arg("--val-stride", st.val_stride)
        .arg("--seed", st.seed)
        .arg("--width", st.base_width)
        .arg("--device", &st.device)
        .resumes(&run_dir);
    if seg == "pointnet2" {
        train = train
            .arg("--levels", st.pointnet2_levels)
            .arg("--npoint-scale", st.pointnet2_npoint_scale);
    }
    let p2net_run = p.run(&format!("p2net-{seg}"));
    let mut steps = vec![
        train,
        Step::new(
            format!("predict-{seg}"),
            format!("{seg}: scores for every point of every sequence"),
            "predict",
        )
        .arg("--model", run_dir.display())
        .arg("--dataset", p.data().display())
        .arg("--sequences", st.all_sequences())
        .arg("--out", p.scores(seg).display())
        .arg("--device", &st.device),
        Step::new(
            format!("train-p2net-{seg}"),
            format!("train P²Net on {seg} scores"),
            "train",
        )
        .arg("--dataset", p.data().display())
        .arg("--scores", p.scores(seg).display())
        .arg("--train", &st.train)
        .arg("--val", &st.val)
        .arg("--out", p2net_run.display())
        .arg("--prev", st.prev)
        .arg("--points", st.p2net_points)
        .arg("--epochs", st.p2net_epochs)
        .arg("--lr", st.p2net_lr)
        .arg("--val-stride", st.val_stride)
        .arg("--seed", st.seed)
        .arg("--device", &st.device)
        .resumes(&p2net_run),
        Step::new(
            format!("calibrate-p2net-{seg}"),
            format!(
                "P²Net on {seg} scores: int8 ranges and the skip rule on the validation sequence"
            ),
            "calibrate",
        )
        .arg("--model", p2net_run.display())
        .arg("--dataset", p.data().display())
        .arg("--scores", p.scores(seg).display())
        .arg("--frame-stride", st.val_stride)
        .switch("--json"),
    ];
    if st.simulated() {
        steps.insert(
            2,
            Step::new(
                format!("bench-predict-{seg}"),
                format!("{seg}: scores of the 64-beam timing sequence"),
                "predict",
            )
            .arg("--model", run_dir.display())
            .arg("--dataset", p.bench_data().display())
            .arg("--sequences", &st.bench_sequence)
            .arg("--out", p.bench_scores(seg).display())
            .arg("--device", &st.device),
        );
    }
    for method in METHODS {
        let trained_on = method.starts_with("p2net").then_some(seg);
        steps.extend(refine_and_eval(st, p, seg, method, trained_on));
    }
    steps
}

/// The paper's cross-segmenter rows: each segmenter's test scores refined
/// by the P²Net trained on every other segmenter's scores (float32).
fn cross_steps(st: &Settings, p: &Paths) -> Vec<Step> {
    let mut steps = Vec::new();
    for seg in &st.segmenters {
        for other in st.segmenters.iter().filter(|o| *o != seg) {
            steps.extend(refine_and_eval(st, p, seg, "p2net", Some(other)));
        }
    }
    steps
}

/// Refine `seg`'s test scores with `method` (P²Net methods: the P²Net
/// trained on `trained_on`'s scores), then the official metric.
fn refine_and_eval(
    st: &Settings,
    p: &Paths,
    seg: &str,
    method: &str,
    trained_on: Option<&str>,
) -> Vec<Step> {
    let name = method_name(seg, method, trained_on);
    let refined = p.refined(seg, &name);
    let mut refine = Step::new(
        format!("refine-{seg}-{name}"),
        match trained_on {
            Some(t) if t != seg => {
                format!("{seg}: refine test sequences with P²Net trained on {t} scores")
            }
            _ => format!("{seg}: refine test sequences with {method}"),
        },
        "refine",
    )
    .arg("--dataset", p.data().display())
    .arg("--scores", p.scores(seg).display())
    .arg("--sequences", &st.test)
    .arg("--out", refined.display())
    .arg("--device", &st.device);
    refine
        .args
        .extend(method_flags(method).iter().map(|s| s.to_string()));
    if let Some(t) = trained_on {
        refine = refine.arg("--model", p.run(&format!("p2net-{t}")).display());
    }
    let eval = Step::new(
        eval_key(seg, method, trained_on),
        format!("{seg} + {name}: official metric"),
        "eval",
    )
    .switch("--json")
    .arg("--dataset", p.data().display())
    .arg("--predictions", refined.display())
    .arg("--sequences", &st.test);
    vec![refine, eval]
}

/// A method's name in keys and directories: the method, with the other
/// segmenter added where a P²Net was trained on another's scores
/// (`p2net-trained-on-pointnet2`).
fn method_name(seg: &str, method: &str, trained_on: Option<&str>) -> String {
    match trained_on {
        Some(t) if t != seg => format!("{method}-trained-on-{t}"),
        _ => method.to_string(),
    }
}

fn eval_key(seg: &str, method: &str, trained_on: Option<&str>) -> String {
    format!("eval-{seg}-{}", method_name(seg, method, trained_on))
}

/// Time every stage with the first segmenter's scores and P²Net, and
/// every segmenter: on the simulated 64-beam sequence, or on the first
/// test sequence of `--dataset` (its first `bench_frames` frames).
fn bench_step(st: &Settings, p: &Paths) -> Step {
    let first = &st.segmenters[0];
    let (title, data, scores) = if st.simulated() {
        (
            "time every stage per 64-beam frame",
            p.bench_data(),
            p.bench_scores(first),
        )
    } else {
        (
            "time every stage per frame of the first test sequence",
            p.data(),
            p.scores(first),
        )
    };
    let mut step = Step::new("bench", title, "bench")
        .arg("--dataset", data.display())
        .arg("--sequence", &st.bench_sequence)
        .arg("--scores", scores.display())
        .arg("--model", p.run(&format!("p2net-{first}")).display())
        .arg("--device", &st.device)
        .arg("--precision", "auto")
        .arg("--skip", "auto")
        .switch("--json");
    if !st.simulated() {
        step = step.arg("--frames", st.bench_frames);
    }
    for seg in &st.segmenters {
        step = step.arg("--segmenter", p.run(seg).display());
    }
    step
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
    let markdown = report.markdown() + &ablation_section(&paths, &st.segmenters[0])?;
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
