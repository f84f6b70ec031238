//! The demo's steps: which subcommands run, in which order, with which
//! flags ([`plan`]).

use std::path::Path;

use anyhow::{Context, Result};

use super::{DatasetSettings, Paths, Settings, Step};

/// The methods every segmenter's scores are refined with: the baselines
/// (RangeNet++'s kNN with its defaults), then P²Net; `p2net-fast` is
/// P²Net with `--precision auto --skip auto` (int8 where the CPU has a
/// kernel for it, settled points skipped by the calibrated rule).
pub(super) const METHODS: [&str; 6] = [
    "none",
    "temporal-vote",
    "rangenet-knn",
    "rangenet-knn-temporal",
    "p2net",
    "p2net-fast",
];

/// `p2net refine` flags of a demo method.
fn method_flags(method: &str) -> &'static [&'static str] {
    match method {
        "none" => &["--method", "none"],
        "temporal-vote" => &["--method", "temporal-vote"],
        "rangenet-knn" => &["--method", "rangenet-knn"],
        "rangenet-knn-temporal" => &["--method", "rangenet-knn-temporal"],
        "p2net" => &["--method", "p2net"],
        _ => &["--method", "p2net", "--precision", "auto", "--skip", "auto"],
    }
}

/// Every step of the demo, in order.
pub(super) fn plan(st: &Settings, p: &Paths) -> Vec<Step> {
    let mut steps = match &st.dataset {
        None => simulate_steps(st, p),
        Some(ds) => dataset_steps(st, ds, p),
    };
    let poses = match st.poses.as_deref() {
        None => None,
        Some("odometry") => {
            steps.push(
                Step::new(
                    "odometry",
                    "estimate the poses from the scans (p2net odometry)",
                    "odometry",
                )
                .arg("--dataset", p.data().display())
                .arg("--sequences", st.all_sequences())
                .arg("--out", p.at("odometry").display())
                .switch("--json"),
            );
            Some(p.at("odometry").display().to_string())
        }
        Some(given) => Some(given.to_string()),
    };
    for seg in &st.segmenters {
        steps.extend(segmenter_steps(st, p, seg));
    }
    steps.extend(cross_steps(st, p));
    steps.push(bench_step(st, p));
    steps.push(ablation_step(st, p));
    if let Some(poses) = poses {
        for step in &mut steps {
            if step.reads_poses() {
                step.push_arg("--poses", &poses);
            }
        }
    }
    steps
}

/// The variants the demo's ablation trains (besides `paper` and the
/// baselines, which `p2net ablate` always has).
const ABLATION_VARIANTS: &str =
    "prev1,prev3,neighbours3,spatial8,spatial8-balanced,pool-spatial8,pool-residual-spatial8";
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
pub(super) fn ablation_section(p: &Paths, seg: &str, simulated: bool) -> Result<String> {
    let md = std::fs::read_to_string(p.at("ablation/ablation.md"))
        .context("reading the ablation's table")?;
    let body = md.split_once('\n').map_or("", |(_, rest)| rest);
    Ok(format!(
        "\n## Ablation: P²Net variants on {seg} scores ({} data, small budget)\n\n\
         `p2net ablate` with `--hidden {ABLATION_HIDDEN}` and half the epochs above, so its \
         `paper` row is not the P²Net row of Table III.\n{}",
        if simulated {
            "simulated"
        } else {
            "the dataset's"
        },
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
    let external = st.is_external(seg);
    let run_dir = p.run(seg);
    let train_base = |key: String, title: String, train: &str, run_dir: &Path| {
        let step = Step::new(key, title, "train-base")
            .arg("--arch", seg)
            .arg("--dataset", p.data().display())
            .arg("--train", train)
            .arg("--val", &st.val)
            .arg("--out", run_dir.display())
            .arg("--points", st.base_points)
            .arg("--epochs", st.base_epochs)
            .arg("--val-stride", st.val_stride)
            .arg("--seed", st.seed)
            .arg("--width", st.base_width)
            .arg("--device", &st.device)
            .resumes(run_dir);
        if seg == "pointnet2" {
            step.arg("--levels", st.pointnet2_levels)
                .arg("--npoint-scale", st.pointnet2_npoint_scale)
        } else {
            step
        }
    };
    let train = train_base(
        format!("train-{seg}"),
        format!("train {seg}"),
        &st.train,
        &run_dir,
    );
    // `--oof`: one more segmenter per training sequence, trained on the
    // others; `p2net predict` scores each sequence with the first model
    // that did not train on it (the full one for validation and test).
    let train_ids: Vec<&str> = st.train.split(',').filter(|s| !s.is_empty()).collect();
    let folds: Vec<(String, Step)> = if st.oof && train_ids.len() > 1 {
        train_ids
            .iter()
            .map(|held| {
                let others: Vec<&str> = train_ids.iter().copied().filter(|s| s != held).collect();
                let dir = p.run(&format!("{seg}-without-{held}"));
                let step = train_base(
                    format!("train-{seg}-without-{held}"),
                    format!("train {seg} without sequence {held} (out-of-fold scores)"),
                    &others.join(","),
                    &dir,
                );
                (dir.display().to_string(), step)
            })
            .collect()
    } else {
        Vec::new()
    };
    let p2net_run = p.run(&format!("p2net-{seg}"));
    let mut train_p2net = Step::new(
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
    .resumes(&p2net_run);
    if st.p2net_paper {
        train_p2net = train_p2net.switch("--paper");
    }
    let mut predict = Step::new(
        format!("predict-{seg}"),
        format!("{seg}: scores for every point of every sequence"),
        "predict",
    )
    .arg("--model", run_dir.display());
    for (dir, _) in &folds {
        predict = predict.arg("--model", dir);
    }
    let predict = predict
        .arg("--dataset", p.data().display())
        .arg("--sequences", st.all_sequences())
        .arg("--out", p.scores(seg).display())
        .arg("--device", &st.device);
    let mut calibrate = Step::new(
        format!("calibrate-p2net-{seg}"),
        format!("P²Net on {seg} scores: int8 ranges and the skip rule on the validation sequence"),
        "calibrate",
    )
    .arg("--model", p2net_run.display())
    .arg("--dataset", p.data().display())
    .arg("--scores", p.scores(seg).display())
    .arg("--frame-stride", st.val_stride)
    .switch("--json");
    if st.val.is_empty() {
        // Without validation sequences the calibration (int8 ranges, the
        // skip rule) is measured on the training ones.
        calibrate = calibrate.arg("--sequences", &st.train);
    }
    let mut steps = if external {
        vec![train_p2net, calibrate]
    } else {
        let mut steps = vec![train];
        steps.extend(folds.into_iter().map(|(_, step)| step));
        steps.extend([predict, train_p2net, calibrate]);
        steps
    };
    if st.simulated() {
        // After the segmenter's scores (`predict`), before P²Net's training.
        let at = steps.len() - 2;
        steps.insert(
            at,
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

pub(super) fn eval_key(seg: &str, method: &str, trained_on: Option<&str>) -> String {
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
    for seg in st.segmenters.iter().filter(|s| !st.is_external(s)) {
        step = step.arg("--segmenter", p.run(seg).display());
    }
    step
}
