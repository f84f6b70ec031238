//! `p2net bench`: median time per frame of every pipeline stage (the
//! paper's Table IV, and the odometry). The timing loop is
//! `p2net_temporal::bench`; the odometry and the networks asked for (base
//! segmenters, P²Net's reference and fast path, P²Net on `--device`) are
//! `p2net_temporal::bench::Stage`s timed after each frame's features
//! (`network_stages` below).

use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;

use p2net_refiner::bench::{Agreement, FastReport, P2netStage, refine_total};

use anyhow::{Context, Result};

use crate::args;
use p2net_kitti::Dataset;
use p2net_kitti::LabelConfig;
use p2net_models::segmenters::Segmenter;
use p2net_models::{InferenceOptions, load_inference};
use p2net_temporal::bench::{BenchOptions, BenchReport, Machine, Stage, bench_sequence, machine};
use p2net_temporal::{DEFAULT_PREV, FeatureLayout, Features, StreamStep};

use crate::common::{ConfigArg, one_sequence, progress};
use crate::refine::FastArgs;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in SemanticKITTI layout
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    #[command(flatten)]
    pub poses: crate::poses::PosesArg,
    /// Sequence id, e.g. 08
    #[arg(long, value_name = "XX")]
    pub sequence: String,
    /// Scores root (SCORES/sequences/XX/scores/NNNNNN.npy) [default: uniform scores 1/q]
    #[arg(long, value_name = "DIR")]
    pub scores: Option<PathBuf>,
    /// Time only the first N frames [default: all]
    #[arg(long, value_name = "N", value_parser = args::count)]
    pub frames: Option<usize>,
    /// Number of previous frames K [default: the --model run's, else 2];
    /// with --model the run's feature (K and any variant neighbours) is timed
    #[arg(long, value_name = "K", value_parser = args::prev_frames)]
    pub prev: Option<usize>,
    /// Worker threads [default: all logical CPUs]
    #[arg(long, value_name = "T", value_parser = args::count)]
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
    /// The base segmenters' device: cpu (burn flex), cuda (a build with --features cuda) or gpu (burn wgpu: a build with --features gpu); with --model and a device other than cpu, also P²Net's fp32 network there (stage p2net_gpu, as `refine --device`)
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// With --model: the fast setting timed beside the fp32 reference
    #[command(flatten)]
    pub fast: FastArgs,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
}

type StageError = Box<dyn std::error::Error + Send + Sync>;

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

/// The LiDAR odometry on the frame's scan (what `--poses odometry`
/// costs per frame, on top of the stages that use the poses).
struct OdometryStage {
    odometry: p2net_odometry::Odometry,
}

impl Stage for OdometryStage {
    fn name(&self) -> &str {
        "odometry"
    }
    fn run(&mut self, step: &StreamStep, _features: &Features) -> Result<(), StageError> {
        let what = format!("frame {} of the bench", self.odometry.frames());
        self.odometry
            .register(&step.current.scan.xyz, None, &what)?;
        Ok(())
    }
}

/// The odometry's stage, first after the features of each frame.
fn odometry_stage() -> Box<dyn Stage> {
    let odometry = p2net_odometry::Odometry::new(p2net_odometry::OdometryConfig::default())
        .expect("the default odometry config is valid");
    Box::new(OdometryStage { odometry })
}

/// Where the P²Net stages of one run record what they see: the reference
/// and the fast stage in `seen`, the stage on `--device` in `on_device`,
/// with that network's description once loaded.
#[derive(Default)]
struct Seen {
    seen: Rc<RefCell<Agreement>>,
    on_device: Rc<RefCell<Agreement>>,
    device_precision: Option<String>,
}

/// Stages timed after the features of each frame: the odometry, then the
/// networks asked for.
fn network_stages(
    args: &Args,
    config: &LabelConfig,
    record: &mut Seen,
) -> Result<Vec<Box<dyn Stage>>> {
    let seen = &record.seen;
    let mut stages: Vec<Box<dyn Stage>> = vec![odometry_stage()];
    if !args.segmenter.is_empty() {
        // Opened once (a wgpu device lists its adapters first).
        let device = p2net_models::device_from_name(&args.device)?;
        for run in &args.segmenter {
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
    }
    if let Some(run) = &args.model {
        let load = |options: &InferenceOptions| {
            load_inference(
                run,
                p2net_models::Which::Best,
                config.num_classes(),
                &config.fingerprint(),
                options,
            )
            .with_context(|| format!("--model {}", run.display()))
        };
        let (run_config, reference) = load(&InferenceOptions::default())?;
        anyhow::ensure!(
            args.prev.is_none_or(|k| k == run_config.net.k),
            "--model {} uses K = {} previous frames, but --prev is {}",
            run.display(),
            run_config.net.k,
            args.prev.unwrap_or_default()
        );
        stages.push(Box::new(P2netStage::reference(
            reference.clone(),
            config,
            seen.clone(),
        )));
        let options = args.fast.options();
        if options != InferenceOptions::default() {
            let (_, fast) = load(&options)?;
            for note in fast.notes() {
                eprintln!("note: {note}");
            }
            stages.push(Box::new(P2netStage::fast(fast, config, seen.clone())));
        }
        if !p2net_models::is_host_device(&args.device) {
            let offloaded = p2net_models::DeviceNet::new(reference.fp32(), &args.device)
                .with_context(|| format!("--device {}", args.device))?;
            let net = reference.with_offload(std::sync::Arc::new(offloaded))?;
            record.device_precision = Some(net.precision_name());
            stages.push(Box::new(P2netStage::offloaded(
                net,
                config,
                seen.clone(),
                record.on_device.clone(),
            )));
        }
    }
    Ok(stages)
}

/// The fast setting's description, from a stage list built by
/// [`network_stages`] (loaded again: cheap, and keeps the stages opaque).
fn fast_report(args: &Args, config: &LabelConfig, seen: &Agreement) -> Result<Option<FastReport>> {
    let (Some(run), options) = (&args.model, args.fast.options()) else {
        return Ok(None);
    };
    if options == InferenceOptions::default() {
        return Ok(None);
    }
    let (_, net) = load_inference(
        run,
        p2net_models::Which::Best,
        config.num_classes(),
        &config.fingerprint(),
        &options,
    )?;
    Ok(Some(seen.report(&net)))
}

/// The feature timed: the --model run's (read from its config), else the
/// paper's with --prev previous frames.
fn layout(args: &Args) -> Result<FeatureLayout> {
    Ok(match &args.model {
        Some(run) => p2net_models::load_run_config(run)
            .with_context(|| format!("--model {}", run.display()))?
            .net
            .layout(),
        None => FeatureLayout::paper(args.prev.unwrap_or(DEFAULT_PREV)),
    })
}

pub fn run(args: Args) -> Result<()> {
    if let Some(t) = args.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build_global()
            .context("setting up the thread pool")?;
    }
    // A P2NET_CPU this CPU cannot run is refused before any work.
    p2net_cpu::selected()?;
    let config = args.config.load()?;
    let q = config.num_classes();
    let ds = Dataset::open(&args.dataset)?;
    let seq = one_sequence(&ds, &args.sequence)?;
    // `--poses odometry`: estimated into a temporary cache (bench writes
    // no files).
    let cache = tempfile::tempdir().context("a temporary directory for the odometry's poses")?;
    let ds = args
        .poses
        .dataset(&ds, std::slice::from_ref(&seq.id), cache.path())?;
    let seq = ds.sequence(&seq.id)?;
    let poses = seq.poses()?;
    let scores = match &args.scores {
        Some(p) => Some(Dataset::open(p).context("--scores")?),
        None => None,
    };
    let count = args
        .frames
        .unwrap_or(seq.frames.len())
        .min(seq.frames.len());
    anyhow::ensure!(count > 0, "sequence {}: no frames to time", seq.id);
    let bar = progress(count as u64, "bench");
    let mut record = Seen::default();
    let mut extra = network_stages(&args, &config, &mut record)?;
    let layout = layout(&args)?;
    let opts = BenchOptions {
        q,
        layout,
        max_frames: Some(count),
    };
    let report = bench_sequence(&seq, &poses, scores.as_ref(), opts, &mut extra, |_| {
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    drop(extra);
    let fast = fast_report(&args, &config, &record.seen.borrow())?;
    let on_device = record
        .device_precision
        .map(|p| record.on_device.borrow().report_as(p, None));
    let m = machine();
    let scores_desc = match &args.scores {
        Some(p) => p.display().to_string(),
        None => format!("uniform 1/{q} (no --scores given)"),
    };
    let outcome = Outcome {
        report: &report,
        machine: &m,
        seq: &seq.id,
        layout: &layout,
        scores: &scores_desc,
        fast: fast.as_ref(),
        on_device: on_device.as_ref(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&outcome.to_json())?);
    } else {
        outcome.print_table();
    }
    Ok(())
}

/// What one bench run measured and on what, for its JSON and its table.
#[derive(Clone, Copy)]
struct Outcome<'a> {
    report: &'a BenchReport,
    machine: &'a Machine,
    seq: &'a str,
    layout: &'a FeatureLayout,
    /// Where the scores came from, as printed.
    scores: &'a str,
    fast: Option<&'a FastReport>,
    /// The stage on `--device` (p2net_gpu).
    on_device: Option<&'a FastReport>,
}

/// Whether the fast stage built its own rows (a skip rule): see
/// [`refine_total`].
fn own_rows(fast: Option<&FastReport>) -> bool {
    fast.is_some_and(|f| f.parts_ms.is_some())
}

/// The median of nn's variant-neighbour part (the full frame's).
fn median_variants(r: &BenchReport) -> f64 {
    p2net_temporal::bench::median(
        &r.per_frame
            .iter()
            .map(|t| t.nn_variants_ms)
            .collect::<Vec<_>>(),
    )
}

impl Outcome<'_> {
    fn to_json(self) -> serde_json::Value {
        let Outcome {
            report: r,
            machine: m,
            seq,
            layout,
            scores,
            fast,
            on_device,
        } = self;
        let mut stages: serde_json::Map<String, serde_json::Value> = r
            .stages
            .iter()
            .zip(&r.median_ms)
            .map(|(s, v)| (s.clone(), serde_json::json!(v)))
            .collect();
        let fp32_total = refine_total(r, "p2net", false);
        let fast_total = refine_total(r, "p2net_fast", own_rows(fast));
        if let Some(t) = fast_total.or(fp32_total) {
            stages.insert("refine_total".into(), serde_json::json!(t));
        }
        if let Some(t) = fp32_total {
            stages.insert("refine_total_fp32".into(), serde_json::json!(t));
        }
        let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) if b > 0.0 => Some(a / b),
            _ => None,
        };
        let fast = fast.map(|f| {
            serde_json::json!({
                "precision": f.precision,
                "skip_rule": f.skip,
                "agreement": f.agreement,
                "skipped_fraction": f.skipped_fraction,
                "rechecked_fraction": f.rechecked_fraction,
                "parts_ms": f.parts_ms.map(|p| serde_json::json!({
                    "skip_rule": p[0], "neighbours": p[1], "features": p[2], "network": p[3],
                })),
                "network_speedup": ratio(r.stage_ms("p2net"), r.stage_ms("p2net_fast")),
                "refine_total_speedup": ratio(fp32_total, fast_total),
                "note": "agreement: fraction of points whose label equals the fp32, no-skip label on the benched frames; rechecked: int8 near ties run again at higher precision; parts_ms: with a skip rule p2net_fast decides the skipped points first, then searches the spatial and further neighbours and builds the features of the others only (refine_total: align + the previous-frame part of nn + p2net_fast); speedups: fp32 time / fast time, same run",
            })
        });
        let on_device = on_device.map(|d| {
            let total = refine_total(r, "p2net_gpu", false);
            serde_json::json!({
                "precision": d.precision,
                "agreement": d.agreement,
                "refine_total": total,
                "network_speedup": ratio(r.stage_ms("p2net"), r.stage_ms("p2net_gpu")),
                "refine_total_speedup": ratio(fp32_total, total),
                "note": "p2net_gpu: the fp32 network's layers on --device (features, head and softmax on the host), as `refine --device`; agreement: fraction of points whose label equals the CPU fp32 label; speedups: CPU fp32 time / device time, same run",
            })
        });
        serde_json::json!({
            "sequence": seq,
            "frames": r.frames,
            "points_mean": r.points_mean,
            "prev": layout.prev,
            "neighbours": layout.neighbours,
            "spatial": layout.spatial,
            "scores": scores,
            "stages_ms": stages,
            "fast": fast,
            "device": on_device,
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
                "cpu_tier": p2net_cpu::selected_or_native().name(),
                "cpu_tier_native": p2net_cpu::native().name(),
                "cpu_features": p2net_cpu::features().names(),
            },
        })
    }

    fn print_table(self) {
        let Outcome {
            report: r,
            machine: m,
            seq,
            layout,
            scores,
            fast,
            on_device,
        } = self;
        println!(
            "sequence {seq}: {} frames, {:.0} points per frame on average, K = {}{}",
            r.frames,
            r.points_mean,
            layout.prev,
            if layout.is_paper() {
                String::new()
            } else {
                format!(
                    ", {} neighbours per previous frame, {} spatial",
                    layout.neighbours, layout.spatial
                )
            }
        );
        println!("scores: {scores}");
        println!("machine: {m}");
        println!("{}", p2net_cpu::describe());
        println!("{:<10} {:>12}", "stage", "median ms");
        for (s, v) in r.stages.iter().zip(&r.median_ms) {
            println!("{s:<10} {v:>12.2}");
        }
        if let Some(t) = refine_total(r, "p2net", false) {
            println!(
                "{:<10} {t:>12.2}  (align + nn + features + p2net + argmax, fp32)",
                "refine"
            );
        }
        if let (Some(t), Some(f)) = (refine_total(r, "p2net_fast", own_rows(fast)), fast) {
            let fp32 = refine_total(r, "p2net", false).unwrap_or(f64::NAN);
            println!(
                "{:<10} {t:>12.2}  (the same with p2net_fast: {}, skip {}; {:.2}x faster than fp32 in this run)",
                "refine",
                f.precision,
                f.skip.map_or("off".to_string(), |s| s.describe()),
                fp32 / t
            );
            println!(
                "p2net_fast: labels equal to fp32's on {:.3} % of points, {:.1} % of points skipped, {:.1} % run again at higher precision (int8 near ties)",
                100.0 * f.agreement,
                100.0 * f.skipped_fraction,
                100.0 * f.rechecked_fraction
            );
            if let Some(p) = f.parts_ms {
                println!(
                    "p2net_fast: skip rule first {:.2} ms, then for the points left the spatial neighbours {:.2}, features {:.2}, network {:.2} (the refine total counts nn without its spatial part, {:.2} ms)",
                    p[0],
                    p[1],
                    p[2],
                    p[3],
                    median_variants(r)
                );
            }
        }
        if let (Some(t), Some(d)) = (refine_total(r, "p2net_gpu", false), on_device) {
            let fp32 = refine_total(r, "p2net", false).unwrap_or(f64::NAN);
            println!(
                "{:<10} {t:>12.2}  (the same with p2net_gpu: {}; {:.2}x the CPU's fp32 speed in this run)",
                "refine",
                d.precision,
                fp32 / t
            );
            println!(
                "p2net_gpu: labels equal to the CPU fp32 ones on {:.3} % of points",
                100.0 * d.agreement
            );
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
            layout: FeatureLayout::paper(2),
            max_frames: None,
        };
        let r = bench_sequence(&s, &poses, None, opts, &mut Vec::new(), |_| {}).unwrap();
        assert_eq!(r.frames, 3);
        assert_eq!(r.stages, ["load", "align", "nn", "features", "total"]);
        let v = Outcome {
            report: &r,
            machine: &machine(),
            seq: "00",
            layout: &FeatureLayout::paper(2),
            scores: "uniform",
            fast: None,
            on_device: None,
        }
        .to_json();
        for k in ["load", "align", "nn", "features", "total"] {
            assert!(v["stages_ms"][k].as_f64().unwrap() >= 0.0, "{k}");
        }
        assert_eq!(v["frames"], 3);
        assert!(v["machine"]["cpu"].is_string());
        // The command itself, on the same data.
        let args = Args {
            dataset: tmp.path().to_path_buf(),
            poses: crate::poses::PosesArg::default(),
            sequence: "00".into(),
            scores: None,
            frames: Some(2),
            prev: Some(2),
            threads: None,
            config: ConfigArg { config: None },
            model: None,
            segmenter: Vec::new(),
            device: "cpu".into(),
            fast: FastArgs {
                precision: p2net_models::Precision::Fp32,
                skip: p2net_models::SkipMode::Off,
            },
            json: true,
        };
        run(args).unwrap();
    }
}
