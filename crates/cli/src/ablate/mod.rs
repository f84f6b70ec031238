//! `p2net ablate`: the study the paper left as future work. Every variant of
//! the P²Net feature (more previous frames, more neighbours in each, spatial
//! neighbours in the current frame) is trained with the same budget and
//! seed, refines the test sequences and is scored with the official metric,
//! beside the baselines (`none`, `temporal-vote`, `knn-vote`,
//! `rangenet-knn`, `rangenet-knn-temporal`) and the
//! paper's configuration (`paper`); one table, `ablation.md` /
//! `ablation.json`.
//!
//! Each variant is `p2net train` + `p2net refine` + `p2net eval` run as
//! child processes, exactly as a user would run them (the demo's steps,
//! [`crate::demo::run_step`]): a finished step is recorded under
//! `OUT/.done/`, so a rerun skips the variants already done and continues an
//! interrupted training with `--resume`. The time per frame is measured
//! afresh on every run, for all rows in the same sitting, on the first
//! frames of the first test sequence (the pipeline of `p2net bench`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use p2net_kitti::{Dataset, PosesAt, atomic_write_bytes, parse_sequence_list};
use p2net_temporal::bench::machine;
use serde::{Deserialize, Serialize};

use crate::args;
use crate::common::ConfigArg;
use crate::demo::{Step, claim_out_dir, run_step};

mod report;
mod timing;
pub use report::PLOT_FILE;
use report::{markdown, plot_against_k};
use timing::time_row;

/// The named variants: (name, `p2net train` flags). `paper` is the paper's
/// configuration (K = 2, one neighbour per previous frame, no spatial, the
/// direct head); the feature variants keep the paper's direct head, so that
/// each differs from `paper` in the feature alone; `residual` and the
/// `pool` ones have the other heads (`pool-residual-spatial8` is `p2net
/// train`'s default with validation sequences, `pool-spatial8` without, but
/// for the widths ablate gives every row). Every row names its
/// head and spatial neighbours, as `p2net train`'s defaults are not the
/// paper's.
pub const NAMED: [(&str, &str); 16] = [
    ("paper", "--head direct --spatial 0"),
    ("prev1", "--head direct --spatial 0 --prev 1"),
    ("prev3", "--head direct --spatial 0 --prev 3"),
    ("prev5", "--head direct --spatial 0 --prev 5"),
    ("neighbours3", "--head direct --spatial 0 --neighbours 3"),
    ("spatial8", "--head direct --spatial 8"),
    (
        "neighbours3-spatial8",
        "--head direct --neighbours 3 --spatial 8",
    ),
    (
        "prev3-neighbours3-spatial8",
        "--head direct --prev 3 --neighbours 3 --spatial 8",
    ),
    // The loss weighted by class (rare classes count more per point).
    (
        "balanced",
        "--head direct --spatial 0 --class-weights inverse-sqrt",
    ),
    (
        "spatial8-balanced",
        "--head direct --spatial 8 --class-weights inverse-sqrt",
    ),
    // The network corrects the segmenter's log-probabilities.
    ("residual", "--head residual --spatial 0"),
    ("residual-spatial8", "--head residual --spatial 8"),
    // The network weighs the point's and its neighbours' log-scores.
    ("pool", "--head pool --spatial 0"),
    ("pool-spatial8", "--head pool --spatial 8"),
    // The pool plus a per-class correction weighted on validation
    // (`p2net train`'s default with validation sequences).
    ("pool-residual-spatial8", "--head pool-residual --spatial 8"),
    (
        "pool-spatial8-augmented",
        "--head pool --spatial 8 --augment-temperature 2 --augment-confusion 0.1 --augment-drop 0.1",
    ),
];

/// The baselines, always rows of the table: `p2net refine --method NAME`.
/// The rangenet-knn rows run with RangeNet++'s defaults (k = 5, 5 x 5,
/// sigma 1, cut-off 1 m) on the HDL-64's range image.
pub const BASELINES: [&str; 5] = [
    "none",
    "temporal-vote",
    "knn-vote",
    "rangenet-knn",
    "rangenet-knn-temporal",
];

/// `p2net train` flags that ablate sets for every variant alike (the
/// budget and the data); a variant may not set them itself.
const COMMON_FLAGS: [&str; 15] = [
    "--dataset",
    "--scores",
    "--train",
    "--val",
    "--out",
    "--epochs",
    "--points",
    "--lr",
    "--lr-decay",
    "--seed",
    "--hidden",
    "--val-stride",
    "--device",
    "--config",
    "--resume",
];

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in SemanticKITTI layout (with labels/)
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    #[command(flatten)]
    pub poses: crate::poses::PosesArg,
    /// Scores root: SCORES/sequences/XX/scores/NNNNNN.npy
    #[arg(long, value_name = "DIR")]
    pub scores: PathBuf,
    /// Training sequences
    #[arg(long, value_name = "LIST", default_value = "00-03,06,07,09,10")]
    pub train: String,
    /// Validation sequences ("" for none)
    #[arg(long, value_name = "LIST", default_value = "08")]
    pub val: String,
    /// Test sequences: refined and scored
    #[arg(long, value_name = "LIST", default_value = "04,05")]
    pub test: String,
    /// Output: runs/, refined/, ablation.md, ablation.json, settings.json, .done/
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Comma-separated variants: names (paper, prev1, prev3, prev5,
    /// neighbours3, spatial8, neighbours3-spatial8,
    /// prev3-neighbours3-spatial8, balanced, spatial8-balanced, residual,
    /// pool, pool-spatial8, pool-spatial8-augmented) or `p2net
    /// train` flag sets such as
    /// "--prev 4 --spatial 4" [default: all named ones]. The baselines and
    /// `paper` are always rows.
    #[arg(
        long,
        value_name = "LIST",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub variants: Option<Vec<String>>,
    /// Epochs of every variant (as in `p2net train`)
    #[arg(long, value_name = "N", default_value_t = 43, value_parser = args::count)]
    pub epochs: usize,
    /// Points sampled per frame and step, every variant
    #[arg(long, value_name = "N", default_value_t = 75_000, value_parser = args::count)]
    pub points: usize,
    /// Initial learning rate (Adam), every variant
    #[arg(long, value_name = "LR", default_value_t = 0.01, value_parser = args::learning_rate)]
    pub lr: f64,
    /// Learning rate multiplier per epoch
    #[arg(long, value_name = "F", default_value_t = 0.9, value_parser = args::fraction)]
    pub lr_decay: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Hidden layer widths of every variant
    #[arg(
        long,
        value_name = "LIST",
        default_value = "128,1024,512,256,128",
        value_delimiter = ',',
        value_parser = args::layer_width
    )]
    pub hidden: Vec<usize>,
    /// Validate on every S-th frame of the validation sequences
    #[arg(long, value_name = "S", default_value_t = 1, value_parser = args::count)]
    pub val_stride: usize,
    /// Frames of the first test sequence timed per row
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = args::count)]
    pub bench_frames: usize,
    /// cpu (burn flex) or cuda (needs a build with --features cuda)
    #[arg(long, default_value = "cpu")]
    pub device: String,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print ablation.json instead of the table
    #[arg(long)]
    pub json: bool,
}

/// What the steps' results depend on; `OUT/settings.json`. A rerun with
/// other settings is refused (the finished steps would not fit them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Settings {
    dataset: String,
    scores: String,
    train: String,
    val: String,
    test: String,
    epochs: usize,
    points: usize,
    lr: f64,
    lr_decay: f64,
    seed: u64,
    hidden: Vec<usize>,
    val_stride: usize,
    device: String,
    config: Option<String>,
    /// `--poses` as the steps get it: a file or directory (with
    /// `odometry`, the odometry's cache under the output directory).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    poses: Option<String>,
}

/// One row of the study.
#[derive(Debug, Clone, PartialEq)]
pub enum Variant {
    /// `p2net refine --method NAME`, no training.
    Baseline(&'static str),
    /// P²Net trained with these `p2net train` flags.
    P2net { name: String, flags: Vec<String> },
}

impl Variant {
    pub fn name(&self) -> String {
        match self {
            Variant::Baseline(m) => m.to_string(),
            Variant::P2net { name, .. } => name.clone(),
        }
    }

    pub fn flags(&self) -> String {
        match self {
            Variant::Baseline(m) => format!("--method {m}"),
            Variant::P2net { flags, .. } => flags.join(" "),
        }
    }
}

/// A variant's `p2net train` flags, checked: only flags of `p2net train`
/// with valid values, none of those ablate sets for all.
fn checked_flags(item: &str, flags: Vec<String>) -> Result<Vec<String>> {
    for f in &flags {
        let flag = f.split('=').next().unwrap_or(f);
        if COMMON_FLAGS.contains(&flag) {
            bail!(
                "variant {item:?}: {flag} is the same for every variant; give it to `p2net ablate` itself"
            );
        }
    }
    let mut argv = vec!["p2net".to_string(), "train".into()];
    for (flag, value) in [("--dataset", "D"), ("--scores", "S"), ("--out", "O")] {
        argv.push(flag.into());
        argv.push(value.into());
    }
    argv.extend(flags.iter().cloned());
    if let Err(e) = crate::Cli::try_parse_from(&argv) {
        let msg = e.to_string();
        let first = msg
            .lines()
            .next()
            .unwrap_or(&msg)
            .trim_start_matches("error: ");
        bail!("variant {item:?}: not a valid `p2net train` flag set: {first}");
    }
    Ok(flags)
}

/// The variants of `--variants` (names or flag sets), after the baselines
/// and `paper`, each once.
pub fn parse_variants(list: Option<&[String]>) -> Result<Vec<Variant>> {
    let mut out: Vec<Variant> = BASELINES.iter().map(|m| Variant::Baseline(m)).collect();
    let named = |name: &str| -> Option<Variant> {
        NAMED
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, f)| Variant::P2net {
                name: n.to_string(),
                flags: f.split_whitespace().map(String::from).collect(),
            })
    };
    out.push(named("paper").expect("paper is named"));
    let items: Vec<String> = match list {
        Some(l) => l.to_vec(),
        None => NAMED.iter().map(|(n, _)| n.to_string()).collect(),
    };
    for item in items {
        let item = item.trim();
        if item.is_empty() {
            continue;
        }
        let v = if item.starts_with("--") {
            let flags = checked_flags(item, item.split_whitespace().map(String::from).collect())?;
            let name: String = flags
                .iter()
                .map(|f| f.trim_start_matches("--"))
                .collect::<Vec<_>>()
                .join("-")
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            Variant::P2net { name, flags }
        } else if let Some(b) = BASELINES.iter().find(|b| **b == item) {
            Variant::Baseline(b)
        } else if let Some(v) = named(item) {
            v
        } else {
            let names: Vec<&str> = BASELINES
                .iter()
                .copied()
                .chain(NAMED.iter().map(|(n, _)| *n))
                .collect();
            bail!(
                "--variants: unknown variant {item:?} (names: {}; or a flag set of `p2net train` such as \"--prev 4 --spatial 4\")",
                names.join(", ")
            );
        };
        if !out.iter().any(|o| o.name() == v.name()) {
            out.push(v);
        }
    }
    Ok(out)
}

/// A row of `ablation.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Row {
    pub name: String,
    pub flags: String,
    /// Official mIoU on the test sequences, 0..1.
    pub miou: f64,
    pub iou: serde_json::Map<String, serde_json::Value>,
    /// Median ms per frame: see [`TIMING`].
    pub ms_per_frame: f64,
    /// Trainable parameters (0 for the baselines).
    pub params: u64,
    /// The P²Net feature (read from the run's config.json); `None` for
    /// the baselines.
    pub prev: Option<usize>,
    pub neighbours: Option<usize>,
    pub spatial: Option<usize>,
}

/// What `ms_per_frame` counts.
pub const TIMING: &str = "median wall ms per frame on the first frames of the first test sequence, all rows in one sitting: P²Net = align + nearest neighbours (with a variant's further neighbours) + features + network (fp32); temporal-vote = align + nearest neighbours + vote; knn-vote = kd-tree build + vote; rangenet-knn = range-image projection + vote; rangenet-knn-temporal = the previous frames moved and projected + vote; none = 0";

struct Paths {
    out: PathBuf,
}

impl Paths {
    fn run(&self, name: &str) -> PathBuf {
        self.out.join("runs").join(name)
    }
    fn refined(&self, name: &str) -> PathBuf {
        self.out.join("refined").join(name)
    }
}

/// The three steps of a row: train (P²Net), refine, eval.
/// `--poses` for the steps, where the study was given one.
fn poses_flag(st: &Settings) -> Vec<String> {
    st.poses
        .iter()
        .flat_map(|p| ["--poses".to_string(), p.clone()])
        .collect()
}

fn steps(st: &Settings, args: &Args, p: &Paths, v: &Variant) -> Vec<Step> {
    let name = v.name();
    let mut steps = Vec::new();
    let with_config = |s: Step| match &args.config.config {
        Some(c) => s.arg("--config", c.display()),
        None => s,
    };
    let mut refine = Step::new(
        format!("refine-{name}"),
        format!("{name}: refine the test sequences"),
        "refine",
    )
    .arg("--dataset", &st.dataset)
    .arg("--scores", &st.scores)
    .arg("--sequences", &st.test)
    .arg("--out", p.refined(&name).display())
    .arg("--device", &st.device)
    .args(poses_flag(st));
    match v {
        Variant::Baseline(m) => refine = refine.arg("--method", m),
        Variant::P2net { flags, .. } => {
            let run = p.run(&name);
            let train = Step::new(
                format!("train-{name}"),
                format!(
                    "{name}: train P²Net ({})",
                    if flags.is_empty() {
                        "the paper's feature".to_string()
                    } else {
                        v.flags()
                    }
                ),
                "train",
            )
            .arg("--dataset", &st.dataset)
            .arg("--scores", &st.scores)
            .arg("--train", &st.train)
            .arg("--val", &st.val)
            .arg("--out", run.display())
            .arg("--epochs", st.epochs)
            .arg("--points", st.points)
            .arg("--lr", st.lr)
            .arg("--lr-decay", st.lr_decay)
            .arg("--seed", st.seed)
            .arg(
                "--hidden",
                st.hidden
                    .iter()
                    .map(|h| h.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
            )
            .arg("--val-stride", st.val_stride)
            .arg("--device", &st.device)
            .args(poses_flag(st))
            .args(flags.iter().cloned())
            .resumes(&run);
            steps.push(with_config(train));
            refine = refine
                .arg("--method", "p2net")
                .arg("--model", run.display());
        }
    }
    steps.push(with_config(refine));
    let eval = Step::new(
        format!("eval-{name}"),
        format!("{name}: official metric"),
        "eval",
    )
    .switch("--json")
    .arg("--dataset", &st.dataset)
    .arg("--predictions", p.refined(&name).display())
    .arg("--sequences", &st.test);
    steps.push(with_config(eval));
    steps
}

pub fn run(args: Args) -> Result<()> {
    let config = args.config.load()?;
    let variants = parse_variants(args.variants.as_deref())?;
    // The sequence lists are checked before any work.
    for (flag, list) in [("--train", &args.train), ("--test", &args.test)] {
        anyhow::ensure!(
            !parse_sequence_list(list)
                .with_context(|| flag.to_string())?
                .is_empty(),
            "{flag}: no sequences"
        );
    }
    if !args.val.trim().is_empty() {
        parse_sequence_list(&args.val).context("--val")?;
    }
    // `--poses odometry` runs once, here; every step reads its cache.
    let poses = match &args.poses.poses {
        None => None,
        Some(_) => {
            let lists: Vec<&str> = [args.train.as_str(), &args.val, &args.test]
                .into_iter()
                .filter(|l| !l.trim().is_empty())
                .collect();
            let ids = parse_sequence_list(&lists.join(","))?;
            let ds = Dataset::open(&args.dataset).context("--dataset")?;
            match args
                .poses
                .dataset(&ds, &ids, &args.out.join("odometry"))?
                .poses_at
            {
                Some(PosesAt::File(p) | PosesAt::Dir(p)) => Some(p.display().to_string()),
                None => None,
            }
        }
    };
    let st = Settings {
        poses,
        dataset: args.dataset.display().to_string(),
        scores: args.scores.display().to_string(),
        train: args.train.clone(),
        val: args.val.clone(),
        test: args.test.clone(),
        epochs: args.epochs,
        points: args.points,
        lr: args.lr,
        lr_decay: args.lr_decay,
        seed: args.seed,
        hidden: args.hidden.clone(),
        val_stride: args.val_stride,
        device: args.device.clone(),
        config: args.config.config.as_ref().map(|c| c.display().to_string()),
    };
    let paths = Paths {
        out: args.out.clone(),
    };
    claim_out_dir(&paths.out, &st)?;
    let exe = std::env::current_exe().context("locating the p2net binary")?;
    let plan: Vec<(usize, Step)> = variants
        .iter()
        .enumerate()
        .flat_map(|(i, v)| {
            steps(&st, &args, &paths, v)
                .into_iter()
                .map(move |s| (i, s))
        })
        .collect();
    let mut evals: Vec<Option<serde_json::Value>> = vec![None; variants.len()];
    for (n, (i, step)) in plan.iter().enumerate() {
        let (stdout, _) = run_step(&exe, &paths.out, step, n + 1, plan.len())?;
        if step.command_line()[0] == "eval" {
            evals[*i] = Some(serde_json::from_str(&stdout).with_context(|| {
                format!(
                    "reading what `p2net eval` printed for {}",
                    variants[*i].name()
                )
            })?);
        }
    }
    eprintln!(
        "timing every row on {} frame(s) of sequence {}",
        args.bench_frames,
        parse_sequence_list(&args.test)?[0]
    );
    let mut rows = Vec::new();
    for (v, eval) in variants.iter().zip(evals) {
        let eval = eval.context("internal: a row without its eval")?;
        let (ms, params, layout) = time_row(&args, &paths, &config, v, st.poses.as_deref())
            .with_context(|| format!("timing {}", v.name()))?;
        rows.push(Row {
            name: v.name(),
            flags: v.flags(),
            miou: eval["miou"].as_f64().context("eval JSON without miou")?,
            iou: eval["iou"].as_object().cloned().unwrap_or_default(),
            ms_per_frame: ms,
            params,
            prev: layout.map(|l| l.prev),
            neighbours: layout.map(|l| l.neighbours),
            spatial: layout.map(|l| l.spatial),
        });
    }
    let m = machine();
    let json = serde_json::json!({
        "rows": rows,
        "settings": st,
        "timing": TIMING,
        "machine": {"cpu": m.cpu, "logical_cpus": m.logical_cpus, "threads": m.threads},
    });
    let md = markdown(&rows, &st, &m.to_string());
    atomic_write_bytes(
        &paths.out.join("ablation.json"),
        (serde_json::to_string_pretty(&json)? + "\n").as_bytes(),
    )?;
    atomic_write_bytes(&paths.out.join("ablation.md"), md.as_bytes())?;
    if let Some(img) = plot_against_k(&rows) {
        p2net_viz::write_png(&paths.out.join(PLOT_FILE), &img)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print!("{md}");
    }
    Ok(())
}
#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[Variant]) -> Vec<String> {
        v.iter().map(|v| v.name()).collect()
    }

    #[test]
    fn variants_by_name_and_flag_set() {
        let all = parse_variants(None).unwrap();
        assert_eq!(all.len(), BASELINES.len() + NAMED.len());
        assert_eq!(
            &names(&all)[..6],
            [
                "none",
                "temporal-vote",
                "knn-vote",
                "rangenet-knn",
                "rangenet-knn-temporal",
                "paper"
            ]
        );
        let list: Vec<String> = ["prev5", "--prev 3 --spatial 4", "paper", "knn-vote"]
            .map(String::from)
            .to_vec();
        let v = parse_variants(Some(&list)).unwrap();
        assert_eq!(
            names(&v),
            [
                "none",
                "temporal-vote",
                "knn-vote",
                "rangenet-knn",
                "rangenet-knn-temporal",
                "paper",
                "prev5",
                "prev-3-spatial-4"
            ]
        );
        assert_eq!(v[7].flags(), "--prev 3 --spatial 4");
        assert_eq!(v[6].flags(), "--head direct --spatial 0 --prev 5");
        assert_eq!(v[3].flags(), "--method rangenet-knn");
        assert_eq!(v[0].flags(), "--method none");
    }

    #[test]
    fn bad_variants_are_named() {
        let one = |s: &str| {
            parse_variants(Some(&[s.to_string()]))
                .unwrap_err()
                .to_string()
        };
        let e = one("bogus");
        assert!(e.contains("\"bogus\"") && e.contains("prev5"), "{e}");
        let e = one("--neighbours 0");
        assert!(e.contains("--neighbours") && e.contains("1..=16"), "{e}");
        let e = one("--spatial 99");
        assert!(e.contains("--spatial") && e.contains("0..=32"), "{e}");
        let e = one("--epochs 3");
        assert!(e.contains("--epochs is the same for every variant"), "{e}");
        let e = one("--wings 2");
        assert!(e.contains("--wings"), "{e}");
    }
}
