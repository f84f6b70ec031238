//! `p2net refine`: refine the scores of whole sequences (P²Net or a
//! baseline) and write SemanticKITTI predictions.
//!
//! Each sequence is streamed in frame order (kd-trees built once per frame
//! and reused while the frame is among the K previous ones). A producer
//! thread reads frames and builds correspondences / features for the next
//! frames while the network runs on the current one.

use crate::args;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use p2net_kitti::{
    Dataset, LabelConfig, ScoreDtype, Scores, Sequence, SequencePoses, frame_file_name,
    semantic_id, write_labels, write_scores,
};
use p2net_metrics::ConfusionMatrix;
use p2net_models::{
    InferenceNet, InferenceOptions, Precision, SkipMode, Which, device_from_name, load_inference,
};
use p2net_temporal::{CorrespondenceStream, DEFAULT_PREV, Features, KnnVote, knn_vote, load_frame};

use crate::common::{ConfigArg, progress};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// The segmenter's own scores, unchanged
    None,
    /// Scores averaged with the nearest neighbours' in the previous frames
    TemporalVote,
    /// Single-frame 3D kNN vote (RangeNet++-style post-processing)
    KnnVote,
    /// The trained P²Net (--model)
    P2net,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum WhichArg {
    Best,
    Last,
}

impl From<WhichArg> for Which {
    fn from(w: WhichArg) -> Which {
        match w {
            WhichArg::Best => Which::Best,
            WhichArg::Last => Which::Last,
        }
    }
}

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

#[derive(clap::Args)]
pub struct Args {
    /// Run directory of `p2net train` (needed for --method p2net)
    #[arg(long, value_name = "RUN")]
    pub model: Option<PathBuf>,
    /// Dataset root in SemanticKITTI layout
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Scores root: SCORES/sequences/XX/scores/NNNNNN.npy
    #[arg(long, value_name = "DIR")]
    pub scores: PathBuf,
    /// Sequences to refine, e.g. 04,05 or 00-03
    #[arg(long, value_name = "LIST")]
    pub sequences: String,
    /// Output root: OUT/sequences/XX/predictions/NNNNNN.label (raw ids)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = Method::P2net)]
    pub method: Method,
    /// Also write the refined probabilities, OUT/sequences/XX/scores/NNNNNN.npy (float32)
    #[arg(long)]
    pub write_scores: bool,
    /// cpu (burn flex) or cuda (needs a build with --features cuda)
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Which weights of the run
    #[arg(long, value_enum, default_value_t = WhichArg::Best)]
    pub weights: WhichArg,
    /// Previous frames for temporal-vote (P²Net uses its model's K)
    #[arg(long, value_name = "K", default_value_t = DEFAULT_PREV, value_parser = args::prev_frames)]
    pub prev: usize,
    /// temporal-vote: neighbours farther than this (metres) are left out
    #[arg(long, value_name = "M", default_value_t = 0.5, value_parser = args::distance)]
    pub max_dist: f32,
    /// Points per network batch (burn-tensor path, e.g. CUDA)
    #[arg(long, value_name = "N", default_value_t = p2net_models::FoldedNet::DEFAULT_BATCH_ROWS, value_parser = args::count)]
    pub batch: usize,
    #[command(flatten)]
    pub fast: FastArgs,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print a JSON summary
    #[arg(long)]
    pub json: bool,
}

/// What the producer hands over for one frame.
pub(crate) enum Work {
    Scores(Scores),
    Features(Features),
    /// A frame only pushed through the stream (its tree is needed by the
    /// next frames), not refined.
    Skip,
}

pub(crate) struct FrameWork {
    pub frame: u32,
    pub work: Work,
}

/// The refiner of a sequence, in a form the producer thread can run.
#[derive(Clone, Copy)]
pub(crate) enum Producer {
    None,
    TemporalVote {
        k: usize,
        max_dist: f32,
    },
    KnnVote,
    /// P²Net features of every `stride`-th frame (1: all).
    Features {
        k: usize,
        stride: usize,
    },
}

/// Streams `seq` in frame order on a producer thread (bounded, 2 frames
/// ahead) and calls `consume` for each frame on this thread.
pub(crate) fn stream_sequence(
    seq: &Sequence,
    poses: &SequencePoses,
    scores: &Dataset,
    q: usize,
    producer: Producer,
    mut consume: impl FnMut(FrameWork) -> Result<()>,
) -> Result<()> {
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = mpsc::sync_channel::<Result<FrameWork>>(2);
        scope.spawn(move || {
            let k = match producer {
                Producer::TemporalVote { k, .. } | Producer::Features { k, .. } => k,
                _ => 1,
            };
            let mut stream = match CorrespondenceStream::new(k) {
                Ok(s) => s,
                Err(e) => {
                    let _ = tx.send(Err(e.into()));
                    return;
                }
            };
            for (pos, &frame) in seq.frames.iter().enumerate() {
                let item = (|| -> Result<FrameWork> {
                    let (scan, sc) = load_frame(seq, Some(scores), frame, q)?;
                    let work = match producer {
                        Producer::None => Work::Scores(sc),
                        _ => {
                            let label = format!("sequence {} frame {frame}", seq.id);
                            let step = stream.push(
                                label,
                                poses.world_from_velo(frame as usize),
                                scan,
                                sc,
                            )?;
                            match producer {
                                Producer::TemporalVote { max_dist, .. } => {
                                    Work::Scores(step.temporal_vote(max_dist))
                                }
                                Producer::KnnVote => {
                                    Work::Scores(knn_vote(&step.current, &KnnVote::default()))
                                }
                                Producer::Features { stride, .. } if pos % stride.max(1) != 0 => {
                                    Work::Skip
                                }
                                _ => Work::Features(step.features()),
                            }
                        }
                    };
                    Ok(FrameWork { frame, work })
                })();
                let failed = item.is_err();
                if tx.send(item).is_err() || failed {
                    return;
                }
            }
        });
        for item in rx {
            consume(item?)?;
        }
        Ok(())
    })
}

/// Refined scores of one frame, and how many of its points the skip rule
/// left to their own scores.
pub(crate) fn refined_scores(
    work: Work,
    net: Option<&InferenceNet>,
    q: usize,
) -> Result<(Scores, usize)> {
    Ok(match work {
        Work::Scores(s) => (s, 0),
        Work::Features(f) => {
            let net = net.context("features without a network")?;
            let r = net.refine(&f.data, f.n, f.cols)?;
            (Scores::new(f.n, q, r.probs), r.skipped)
        }
        Work::Skip => bail!("internal: a skipped frame has no scores"),
    })
}

/// Ground-truth train ids of a frame.
pub(crate) fn ground_truth(
    seq: &Sequence,
    frame: u32,
    n: usize,
    map: &p2net_kitti::RawToTrain,
) -> Result<Vec<u32>> {
    let raw = seq.read_labels(frame, n)?;
    Ok(raw
        .iter()
        .map(|&l| map.get(semantic_id(l)).unwrap_or(0))
        .collect())
}

/// Checks that a sequence can be worked on (poses, a first score file of
/// the right q) before any work starts.
pub(crate) fn preflight(
    ds: &Dataset,
    scores: &Dataset,
    id: &str,
    q: usize,
    need_labels: bool,
) -> Result<(Sequence, SequencePoses)> {
    let seq = ds.sequence(id)?;
    if seq.frames.is_empty() {
        bail!("sequence {id}: no scans in {}", seq.dir.display());
    }
    if need_labels && !seq.has_labels() {
        bail!("sequence {id}: no labels/ in {}", seq.dir.display());
    }
    let poses = seq
        .poses()
        .with_context(|| format!("sequence {id}: poses and calibration"))?;
    let last = *seq.frames.last().unwrap() as usize;
    if poses.len() <= last {
        bail!(
            "sequence {id}: {} poses in {}, but scans up to frame {last}",
            poses.len(),
            seq.poses_path().display()
        );
    }
    load_frame(&seq, Some(scores), seq.frames[0], q)
        .with_context(|| format!("sequence {id}: scores"))?;
    Ok((seq, poses))
}

fn out_path(out: &Path, seq: &str, sub: &str, frame: u32, ext: &str) -> PathBuf {
    out.join("sequences")
        .join(seq)
        .join(sub)
        .join(frame_file_name(frame, ext))
}

pub fn run(args: Args) -> Result<()> {
    let config: LabelConfig = args.config.load()?;
    let q = config.num_classes();
    let ds = Dataset::open(&args.dataset).context("--dataset")?;
    let scores_ds = Dataset::open(&args.scores).context("--scores")?;
    let ids = p2net_kitti::parse_sequence_list(&args.sequences)?;

    // The model first: a wrong one is refused before any work.
    let net = match args.method {
        Method::P2net => {
            let run = args
                .model
                .as_deref()
                .context("--method p2net needs --model RUN (a `p2net train` run directory)")?;
            let device = device_from_name(&args.device)?;
            let (run_config, net) = load_inference(
                run,
                args.weights.into(),
                q,
                &config.fingerprint(),
                &device,
                &args.fast.options(),
            )?;
            for note in net.notes() {
                eprintln!("note: {note}");
            }
            Some((run_config, net.with_batch_rows(args.batch)))
        }
        _ => {
            anyhow::ensure!(
                args.fast.precision == Precision::Fp32 && args.fast.skip == SkipMode::Off,
                "--precision and --skip apply to --method p2net only"
            );
            None
        }
    };
    let producer = match (&net, args.method) {
        (Some((rc, _)), _) => Producer::Features {
            k: rc.net.k,
            stride: 1,
        },
        (None, Method::TemporalVote) => Producer::TemporalVote {
            k: args.prev,
            max_dist: args.max_dist,
        },
        (None, Method::KnnVote) => Producer::KnnVote,
        _ => Producer::None,
    };
    let mut seqs = Vec::new();
    for id in &ids {
        seqs.push(preflight(&ds, &scores_ds, id, q, false)?);
    }
    let total: usize = seqs.iter().map(|(s, _)| s.frames.len()).sum();
    let bar = progress(total as u64, "refine");
    let classes = config.scored_classes();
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
        stream_sequence(seq, poses, &scores_ds, q, producer, |fw| {
            let t = Instant::now();
            let is_net = matches!(fw.work, Work::Features(_));
            let (refined, skipped_here) = refined_scores(fw.work, net.as_ref().map(|(_, n)| n), q)?;
            skipped += skipped_here;
            if is_net {
                net_seconds += t.elapsed().as_secs_f64();
            }
            let pred = refined.argmax_among(&classes);
            let raw: Vec<u32> = pred.iter().map(|&c| config.train_to_raw(c)).collect();
            write_labels(
                &out_path(&args.out, &seq.id, "predictions", fw.frame, "label"),
                &raw,
            )?;
            if args.write_scores {
                write_scores(
                    &out_path(&args.out, &seq.id, "scores", fw.frame, "npy"),
                    &refined,
                    ScoreDtype::F32,
                )?;
            }
            if labelled {
                let gt = ground_truth(seq, fw.frame, refined.n, &map)?;
                let pred32: Vec<u32> = pred.iter().map(|&c| c as u32).collect();
                conf.add_all(&pred32, &gt);
            }
            frames += 1;
            points += refined.n;
            bar.inc(1);
            Ok(())
        })?;
    }
    bar.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    let report = with_gt.then(|| conf.report(&ignore));
    let method = clap::ValueEnum::to_possible_value(&args.method)
        .map(|v| v.get_name().to_string())
        .unwrap_or_default();
    if args.json {
        let v = serde_json::json!({
            "method": method,
            "sequences": ids,
            "frames": frames,
            "points": points,
            "seconds": seconds,
            "network_seconds": net_seconds,
            "precision": net.as_ref().map(|(_, n)| n.precision_name()),
            "skip_rule": net.as_ref().and_then(|(_, n)| n.skip_rule()),
            "skipped_fraction": (points > 0).then(|| skipped as f64 / points as f64),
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
        if let Some((_, n)) = &net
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
