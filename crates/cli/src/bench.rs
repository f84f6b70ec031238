//! `p2net bench`: median time per frame of every pipeline stage (the
//! paper's Table IV). The timing loop is `p2net_temporal::bench`; later
//! stages (the P²Net network, ...) join by passing a
//! `p2net_temporal::bench::Stage` in `extra_stages` below.

use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::Dataset;
use p2net_kitti::LabelConfig;
use p2net_models::segmenters::Segmenter;
use p2net_models::{FoldedNet, load_model};
use p2net_temporal::bench::{BenchOptions, BenchReport, Machine, Stage, bench_sequence, machine};
use p2net_temporal::{DEFAULT_PREV, Features, StreamStep};

use crate::common::{ConfigArg, one_sequence, progress};

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in SemanticKITTI layout
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Sequence id, e.g. 08
    #[arg(long, value_name = "XX")]
    pub sequence: String,
    /// Scores root (SCORES/sequences/XX/scores/NNNNNN.npy) [default: uniform scores 1/q]
    #[arg(long, value_name = "DIR")]
    pub scores: Option<PathBuf>,
    /// Time only the first N frames [default: all]
    #[arg(long, value_name = "N")]
    pub frames: Option<usize>,
    /// Number of previous frames K
    #[arg(long, value_name = "K", default_value_t = DEFAULT_PREV)]
    pub prev: usize,
    /// Worker threads [default: all logical CPUs]
    #[arg(long, value_name = "T")]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Also time P²Net on each frame's features (a `p2net train` run directory)
    #[arg(long, value_name = "RUN")]
    pub model: Option<PathBuf>,
    /// Also time a base segmenter on each scan (a `p2net train-base` run
    /// directory); may be given more than once
    #[arg(long, value_name = "RUN")]
    pub segmenter: Vec<PathBuf>,
    /// cpu (burn flex) or cuda (needs a build with --features cuda)
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
}

type StageError = Box<dyn std::error::Error + Send + Sync>;

/// The P²Net network on the frame's features (inference form, folded BN).
struct P2netStage(FoldedNet);

impl Stage for P2netStage {
    fn name(&self) -> &str {
        "p2net"
    }
    fn run(&mut self, _step: &StreamStep, features: &Features) -> Result<(), StageError> {
        self.0
            .predict_proba(&features.data, features.n, features.cols)?;
        Ok(())
    }
}

/// A base segmenter on the frame's scan: scores for every point.
struct SegmenterStage {
    name: String,
    segmenter: Segmenter,
    frame: u64,
}

impl Stage for SegmenterStage {
    fn name(&self) -> &str {
        &self.name
    }
    fn run(&mut self, step: &StreamStep, _features: &Features) -> Result<(), StageError> {
        self.frame += 1;
        self.segmenter.infer_frame(&step.current.scan, self.frame)?;
        Ok(())
    }
}

/// Stages timed after the features of each frame: the networks asked for.
fn extra_stages() -> Vec<Box<dyn Stage>> {
    Vec::new()
}

fn network_stages(args: &Args, config: &LabelConfig) -> Result<Vec<Box<dyn Stage>>> {
    let mut stages = extra_stages();
    for run in &args.segmenter {
        let device = p2net_models::device_from_name(&args.device)?;
        let segmenter =
            Segmenter::load(run, p2net_models::segmenters::Which::Best, config, &device)
                .with_context(|| format!("--segmenter {}", run.display()))?;
        let name = segmenter.arch().to_string();
        stages.push(Box::new(SegmenterStage {
            name,
            segmenter,
            frame: 0,
        }));
    }
    if let Some(run) = &args.model {
        let device = p2net_models::device_from_name(&args.device)?;
        let (run_config, net) = load_model(
            run,
            p2net_models::Which::Best,
            config.num_classes(),
            &config.fingerprint(),
            &device,
        )
        .with_context(|| format!("--model {}", run.display()))?;
        anyhow::ensure!(
            run_config.net.k == args.prev,
            "--model {} uses K = {} previous frames, but --prev is {}",
            run.display(),
            run_config.net.k,
            args.prev
        );
        stages.push(Box::new(P2netStage(net)));
    }
    Ok(stages)
}

pub fn run(args: Args) -> Result<()> {
    if let Some(t) = args.threads {
        anyhow::ensure!(t > 0, "--threads must be at least 1");
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build_global()
            .context("setting up the thread pool")?;
    }
    let config = args.config.load()?;
    let q = config.num_classes();
    let ds = Dataset::open(&args.dataset)?;
    let seq = one_sequence(&ds, &args.sequence)?;
    let poses = seq.poses()?;
    let scores = match &args.scores {
        Some(p) => Some(Dataset::open(p).context("--scores")?),
        None => None,
    };
    let count = args
        .frames
        .unwrap_or(seq.frames.len())
        .min(seq.frames.len());
    anyhow::ensure!(count > 0, "--frames 0: nothing to time");
    let bar = progress(count as u64, "bench");
    let mut extra = network_stages(&args, &config)?;
    let opts = BenchOptions {
        q,
        k: args.prev,
        max_frames: Some(count),
    };
    let report = bench_sequence(&seq, &poses, scores.as_ref(), opts, &mut extra, |_| {
        bar.inc(1)
    })?;
    bar.finish_and_clear();
    let m = machine();
    let scores_desc = match &args.scores {
        Some(p) => p.display().to_string(),
        None => format!("uniform 1/{q} (no --scores given)"),
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&to_json(&report, &m, &seq.id, args.prev, &scores_desc))?
        );
    } else {
        print_table(&report, &m, &seq.id, args.prev, &scores_desc);
    }
    Ok(())
}

fn to_json(r: &BenchReport, m: &Machine, seq: &str, k: usize, scores: &str) -> serde_json::Value {
    let stages: serde_json::Map<String, serde_json::Value> = r
        .stages
        .iter()
        .zip(&r.median_ms)
        .map(|(s, v)| (s.clone(), serde_json::json!(v)))
        .collect();
    serde_json::json!({
        "sequence": seq,
        "frames": r.frames,
        "points_mean": r.points_mean,
        "prev": k,
        "scores": scores,
        "stages_ms": stages,
        "nn_detail_ms": {"build": r.nn_build_ms, "query": r.nn_query_ms},
        "cpu_ms": r.cpu_ms.map(|c| serde_json::json!({
            "load": c[0], "align_nn": c[1], "features": c[2],
            "note": "median CPU time of all threads together, ms per frame",
        })),
        "statistic": "median over frames, ms per frame",
        "machine": {
            "cpu": m.cpu,
            "logical_cpus": m.logical_cpus,
            "threads": m.threads,
        },
    })
}

fn print_table(r: &BenchReport, m: &Machine, seq: &str, k: usize, scores: &str) {
    println!(
        "sequence {seq}: {} frames, {:.0} points per frame on average, K = {k}",
        r.frames, r.points_mean
    );
    println!("scores: {scores}");
    println!("machine: {m}");
    println!("{:<10} {:>12}", "stage", "median ms");
    for (s, v) in r.stages.iter().zip(&r.median_ms) {
        println!("{s:<10} {v:>12.2}");
    }
    println!(
        "(nn: tree build {:.2} ms and queries {:.2} ms, run at the same time; paper, Table IV: nearest-neighbour search 1039.79 ms)",
        r.nn_build_ms, r.nn_query_ms
    );
    if let Some(c) = r.cpu_ms {
        println!(
            "CPU time, all threads together (median ms per frame): load {:.2}, align + nn {:.2}, features {:.2}; divided by {} threads: {:.2} for align + nn + features",
            c[0],
            c[1],
            c[2],
            m.threads,
            (c[1] + c[2]) / m.threads as f64
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use p2net_kitti::{Calib, write_calib, write_poses, write_scan};
    use p2net_temporal::synthetic;

    #[test]
    fn times_every_stage() {
        let tmp = tempfile::tempdir().unwrap();
        let seq = tmp.path().join("sequences/00");
        let street = synthetic::Street::new(3, 20.0);
        let mut poses = Vec::new();
        for i in 0..3 {
            write_scan(
                &seq.join(format!("velodyne/{i:06}.bin")),
                &synthetic::scan(&street, i, 16, 256, 5),
            )
            .unwrap();
            poses.push(synthetic::pose(i));
        }
        write_poses(&seq.join("poses.txt"), &poses).unwrap();
        let p = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        write_calib(
            &seq.join("calib.txt"),
            &Calib::new(synthetic::pose(0), [p; 4]),
        )
        .unwrap();
        let ds = Dataset::open(tmp.path()).unwrap();
        let s = ds.sequence("00").unwrap();
        let poses = s.poses().unwrap();
        let opts = BenchOptions {
            q: 20,
            k: 2,
            max_frames: None,
        };
        let r = bench_sequence(&s, &poses, None, opts, &mut extra_stages(), |_| {}).unwrap();
        assert_eq!(r.frames, 3);
        assert_eq!(r.stages, ["load", "align", "nn", "features", "total"]);
        let v = to_json(&r, &machine(), "00", 2, "uniform");
        for k in ["load", "align", "nn", "features", "total"] {
            assert!(v["stages_ms"][k].as_f64().unwrap() >= 0.0, "{k}");
        }
        assert_eq!(v["frames"], 3);
        assert!(v["machine"]["cpu"].is_string());
        // The command itself, on the same data.
        let args = Args {
            dataset: tmp.path().to_path_buf(),
            sequence: "00".into(),
            scores: None,
            frames: Some(2),
            prev: 2,
            threads: None,
            config: ConfigArg { config: None },
            model: None,
            segmenter: Vec::new(),
            device: "cpu".into(),
            json: true,
        };
        run(args).unwrap();
    }
}
