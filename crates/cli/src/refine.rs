//! `p2net refine`: refine the scores of whole sequences (P²Net or a
//! baseline) and write SemanticKITTI predictions.
//!
//! A loop over the online [`Refiner`] ([`refine_sequence`]: a producer
//! thread reads frames and builds correspondences / features for the next
//! frames while the network runs on the current one).

use crate::args;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use p2net_kitti::{Dataset, LabelConfig, ScoreDtype, frame_file_name, write_labels, write_scores};
use p2net_metrics::ConfusionMatrix;
use p2net_models::{InferenceOptions, Precision, SkipMode, Which};
use p2net_refiner::{Method, Refiner, RefinerOptions, refine_sequence};
use p2net_temporal::{DEFAULT_PREV, RangeProjection, RangenetKnn};

use crate::common::{ConfigArg, ShardArg, progress};

/// `--precision` and `--skip`, shared by `refine` and `bench`.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct FastArgs {
    /// P²Net network precision: fp32 (the reference), bf16, int8 (needs `p2net
    /// calibrate`), or auto (the fastest this CPU has AMX for that the run is
    /// calibrated for; fp32 without AMX)
    #[arg(long, value_name = "P", default_value = "fp32")]
    pub precision: Precision,
    /// auto: points the run's calibrated rule calls settled keep the
    /// segmenter's scores and skip the network; off: every point runs
    #[arg(long, value_name = "MODE", default_value = "off")]
    pub skip: SkipMode,
}

impl FastArgs {
    pub fn options(&self) -> InferenceOptions {
        InferenceOptions {
            precision: self.precision,
            skip: self.skip,
        }
    }
}

/// The RangeNet++ kNN's flags (`--method rangenet-knn` and
/// `rangenet-knn-temporal`); the defaults are RangeNet++'s, the projection
/// the HDL-64's.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct RangenetArgs {
    /// rangenet-knn: neighbours that vote (at most --search squared, times 1 + --prev for the temporal one)
    #[arg(long, value_name = "K", default_value_t = 5, value_parser = args::int_in(1, p2net_temporal::MAX_KNN))]
    pub knn: usize,
    /// rangenet-knn: side of the range-image window searched (odd)
    #[arg(long, value_name = "S", default_value_t = 5, value_parser = args::odd_in(1, p2net_temporal::MAX_SEARCH))]
    pub search: usize,
    /// rangenet-knn: width in pixels of the Gaussian that weighs the window
    #[arg(long, value_name = "F", default_value_t = 1.0, value_parser = args::f32_in(0.01, 100.0))]
    pub sigma: f32,
    /// rangenet-knn: neighbours farther than this (weighted range difference, metres) do not vote
    #[arg(long, value_name = "M", default_value_t = 1.0, value_parser = args::distance)]
    pub cutoff: f32,
    /// rangenet-knn: range-image rows (64 for the HDL-64)
    #[arg(long, value_name = "H", default_value_t = 64, value_parser = args::int_in(1, 65_536))]
    pub proj_h: usize,
    /// rangenet-knn: range-image columns
    #[arg(long, value_name = "W", default_value_t = 2048, value_parser = args::int_in(1, 65_536))]
    pub proj_w: usize,
    /// rangenet-knn: upper edge of the vertical field of view, degrees
    #[arg(long, value_name = "DEG", default_value_t = 3.0, value_parser = args::f32_in(-90.0, 90.0), allow_negative_numbers = true)]
    pub fov_up: f32,
    /// rangenet-knn: lower edge of the vertical field of view, degrees
    #[arg(long, value_name = "DEG", default_value_t = -25.0, value_parser = args::f32_in(-90.0, 90.0), allow_negative_numbers = true)]
    pub fov_down: f32,
}

impl RangenetArgs {
    /// The parameters, checked across flags (the field of view's order,
    /// k against the window) as clap checks each flag: exit code 2 and the
    /// flags named.
    pub fn params(&self, prev_layers: usize) -> RangenetKnn {
        let params = RangenetKnn {
            k: self.knn,
            search: self.search,
            sigma: self.sigma,
            cutoff: self.cutoff,
            projection: RangeProjection {
                height: self.proj_h,
                width: self.proj_w,
                fov_up: self.fov_up,
                fov_down: self.fov_down,
            },
        };
        let conflict = |msg: String| -> ! {
            clap::Error::raw(clap::error::ErrorKind::ArgumentConflict, format!("{msg}\n")).exit()
        };
        if self.fov_up <= self.fov_down {
            conflict(format!(
                "--fov-up {} must be above --fov-down {}",
                self.fov_up, self.fov_down
            ));
        }
        let most = (1 + prev_layers) * self.search * self.search;
        if self.knn > most {
            conflict(format!(
                "--knn {} is more than the {most} pixels searched (--search {} squared{})",
                self.knn,
                self.search,
                if prev_layers > 0 {
                    format!(", times 1 + --prev {prev_layers}")
                } else {
                    String::new()
                }
            ));
        }
        params
    }
}

#[derive(clap::Args)]
pub struct Args {
    /// Run directory of `p2net train` (needed for --method p2net)
    #[arg(long, value_name = "RUN")]
    pub model: Option<PathBuf>,
    /// Dataset root in SemanticKITTI layout
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    #[command(flatten)]
    pub poses: crate::poses::PosesArg,
    /// Scores root: SCORES/sequences/XX/scores/NNNNNN.npy
    #[arg(long, value_name = "DIR")]
    pub scores: PathBuf,
    /// Sequences to refine, e.g. 04,05 or 00-03
    #[arg(long, value_name = "LIST")]
    pub sequences: String,
    /// Output root: OUT/sequences/XX/predictions/NNNNNN.label (raw ids)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[arg(long, default_value = "p2net", value_parser = args::method_parser())]
    pub method: Method,
    /// Also write the refined probabilities, OUT/sequences/XX/scores/NNNNNN.npy (float32)
    #[arg(long)]
    pub write_scores: bool,
    /// cpu: refining runs on the host (`p2net info --cpu` shows its SIMD tier); gpu / wgpu
    /// (a build with --features p2net-models/gpu; `p2net info --gpu` lists the adapters):
    /// P²Net's layers run there in fp32, the rest of the refinement on the host
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Which weights of the run
    #[arg(long, default_value = "best", value_parser = args::which)]
    pub weights: Which,
    /// Previous frames for temporal-vote and rangenet-knn-temporal (P²Net uses its model's K)
    #[arg(long, value_name = "K", default_value_t = DEFAULT_PREV, value_parser = args::prev_frames)]
    pub prev: usize,
    /// temporal-vote: neighbours farther than this (metres) are left out
    #[arg(long, value_name = "M", default_value_t = 0.5, value_parser = args::distance)]
    pub max_dist: f32,
    #[command(flatten)]
    pub fast: FastArgs,
    #[command(flatten)]
    pub rangenet: RangenetArgs,
    #[command(flatten)]
    pub shard: ShardArg,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print a JSON summary
    #[arg(long)]
    pub json: bool,
}

use p2net_refiner::{ground_truth, preflight};

fn out_path(out: &Path, seq: &str, sub: &str, frame: u32, ext: &str) -> PathBuf {
    out.join("sequences")
        .join(seq)
        .join(sub)
        .join(frame_file_name(frame, ext))
}

pub fn run(args: Args) -> Result<()> {
    // Checked across flags before anything is read, like each flag alone.
    let temporal_layers = if args.method == Method::RangenetKnnTemporal {
        args.prev
    } else {
        0
    };
    let rangenet = args.rangenet.params(temporal_layers);
    let config: LabelConfig = args.config.load()?;
    let q = config.num_classes();
    let ds = Dataset::open(&args.dataset).context("--dataset")?;
    let scores_ds = Dataset::open(&args.scores).context("--scores")?;
    let ids = args.shard.sequences(&args.sequences)?;
    let ds = args.poses.dataset(&ds, &ids, &args.out)?;

    // The model first: a wrong one is refused before any work.
    if args.method == Method::P2net && args.model.is_none() {
        bail!("--method p2net needs --model RUN (a `p2net train` run directory)");
    }
    anyhow::ensure!(
        args.method == Method::P2net || args.fast.options() == InferenceOptions::default(),
        "--precision and --skip apply to --method p2net only"
    );
    let on_device = !p2net_models::is_host_device(&args.device);
    let mut fast = args.fast.options();
    if on_device {
        if args.method != Method::P2net {
            // A device this build or machine lacks is an error for every
            // method (`demo`/`ablate --device` pass it to all of them); for
            // P²Net, opening its network there below says so.
            p2net_models::device_from_name(&args.device).context("--device")?;
            eprintln!(
                "note: --device {}: --method {} has no network; it runs on the CPU",
                args.device,
                args.method.name()
            );
        } else if fast.precision == Precision::Auto {
            // auto: the fastest the machine runs the network at; on a
            // device, its float32 (the reduced ones are the CPU's kernels).
            fast.precision = Precision::Fp32;
            eprintln!(
                "note: --precision auto with --device {}: fp32 there",
                args.device
            );
        }
    }
    let options = RefinerOptions {
        rangenet,
        method: args.method,
        // The refiner itself runs on the host; another device gets the
        // network's layers below.
        device: "cpu".into(),
        weights: args.weights,
        prev: args.prev,
        max_dist: args.max_dist,
        fast,
        config: config.clone(),
        ..RefinerOptions::default()
    };
    let mut refiner = Refiner::load(args.model.as_deref(), options)?;
    if on_device && args.method == Method::P2net {
        refiner
            .offload_network(|net| {
                Ok(std::sync::Arc::new(p2net_models::DeviceNet::new(
                    net,
                    &args.device,
                )?))
            })
            .context("--device")?;
    }
    let scorer = refiner.scorer();
    let network = scorer.network();
    for note in network.map(|n| n.notes()).unwrap_or_default() {
        eprintln!("note: {note}");
    }
    let mut seqs = Vec::new();
    for id in &ids {
        seqs.push(preflight(&ds, &scores_ds, id, q, false)?);
    }
    let total: usize = seqs.iter().map(|(s, _)| s.frames.len()).sum();
    let bar = progress(total as u64, "refine");
    let ignore: Vec<bool> = (0..q).map(|c| config.is_ignored(c)).collect();
    let map = config.raw_to_train();
    let mut conf = ConfusionMatrix::new(q);
    let mut with_gt = true;
    let (mut frames, mut points) = (0usize, 0usize);
    let t0 = Instant::now();
    let mut net_seconds = 0.0f64;
    let mut skipped = 0usize;
    for (seq, poses) in &seqs {
        let labelled = seq.has_labels();
        with_gt &= labelled;
        refine_sequence(
            &mut refiner,
            seq,
            poses,
            &scores_ds,
            1,
            |sf| -> Result<()> {
                let refined = sf.refined.context("internal: a frame was not refined")?;
                write_labels(
                    &out_path(&args.out, &seq.id, "predictions", sf.frame, "label"),
                    &refined.labels,
                )?;
                if args.write_scores {
                    write_scores(
                        &out_path(&args.out, &seq.id, "scores", sf.frame, "npy"),
                        &refined.probs,
                        ScoreDtype::F32,
                    )?;
                }
                if labelled {
                    let gt = ground_truth(seq, sf.frame, refined.probs.n, &map)?;
                    conf.add_all(&refined.train_ids, &gt);
                }
                frames += 1;
                points += refined.probs.n;
                net_seconds += refined.network_seconds;
                skipped += refined.skipped;
                bar.inc(1);
                Ok(())
            },
        )?;
    }
    bar.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    let report = with_gt.then(|| conf.report(&ignore));
    let method = args.method.name();
    if args.json {
        let v = serde_json::json!({
            "method": method,
            "sequences": ids,
            "frames": frames,
            "points": points,
            "seconds": seconds,
            "network_seconds": net_seconds,
            "precision": network.map(|n| n.precision_name()),
            "skip_rule": network.and_then(|n| n.skip_rule()),
            "skipped_fraction": (network.is_some() && points > 0)
                .then(|| skipped as f64 / points as f64),
            "out": args.out.display().to_string(),
            "miou": report.as_ref().map(|r| r.miou),
            "acc": report.as_ref().map(|r| r.acc),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "refined {frames} frames ({points} points) of {} with {method} in {seconds:.1} s -> {}",
            ids.join(","),
            args.out.display()
        );
        if let Some(n) = network
            && frames > 0
        {
            println!(
                "  network ({}): {:.3} s per frame, {:.0} points/s",
                n.precision_name(),
                net_seconds / frames as f64,
                points as f64 / net_seconds.max(1e-9)
            );
            if let Some(rule) = n.skip_rule() {
                println!(
                    "  skipped {:.1} % of points ({})",
                    100.0 * skipped as f64 / points.max(1) as f64,
                    rule.describe()
                );
            }
        }
        if let Some(r) = report {
            println!(
                "  mIoU {:.2} %, accuracy {:.2} % (official metric; `p2net eval` gives the full table)",
                100.0 * r.miou,
                100.0 * r.acc
            );
        }
    }
    Ok(())
}
