//! `p2net calibrate`: what the fast inference settings need from data,
//! measured on a trained run's validation sequences and written to
//! `RUN/calibration.json`: the activation range of every hidden channel
//! (for `--precision int8`) and the skip rule (for `--skip auto`): the
//! loosest of a grid that, with the int8 network on the points it does not
//! skip, keeps validation mIoU within `--tolerance` of running every point
//! through the float32 network and leaves at least `--min-agreement` of the
//! labels as that network gives them.

use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::{Dataset, LabelConfig, Scores, Sequence, SequencePoses};
use p2net_metrics::ConfusionMatrix;
use p2net_models::{
    ActivationRanges, CONFIDENCE_GRID, Calibration, DISTANCE_GRID, Kernel, P2NET_VERSION, Reduced,
    SkipChoice, SkipRule, SkipTrial, Which, agreement, file_checksum,
};
use p2net_refiner::{Method, Prepared, Refiner, RefinerOptions, prepare_sequence};
use p2net_temporal::Features;

use crate::args;
use crate::common::{ConfigArg, progress};
use crate::refine::{WhichArg, ground_truth, preflight};

#[derive(clap::Args)]
pub struct Args {
    /// Run directory of `p2net train`
    #[arg(long, value_name = "RUN")]
    pub model: PathBuf,
    /// Dataset root in SemanticKITTI layout (with labels)
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Scores root: SCORES/sequences/XX/scores/NNNNNN.npy
    #[arg(long, value_name = "DIR")]
    pub scores: PathBuf,
    /// Sequences to calibrate on [default: the run's validation sequences]
    #[arg(long, value_name = "LIST")]
    pub sequences: Option<String>,
    /// Which weights of the run
    #[arg(long, value_enum, default_value_t = WhichArg::Best)]
    pub weights: WhichArg,
    /// Use every S-th frame (all frames still pass through the stream)
    #[arg(long, value_name = "S", default_value_t = 1, value_parser = args::count)]
    pub frame_stride: usize,
    /// The skip rule may cost at most this many mIoU points on these sequences
    #[arg(long, value_name = "POINTS", default_value_t = 0.1, value_parser = args::float_in(0.0, 100.0))]
    pub tolerance: f64,
    /// ... and, with the int8 network, must leave at least this fraction of
    /// labels as the float32 network on every point gives them
    #[arg(long, value_name = "F", default_value_t = 0.998, value_parser = args::float_in(0.0, 1.0))]
    pub min_agreement: f64,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print the calibration as JSON
    #[arg(long)]
    pub json: bool,
}

/// `each(sequence, frame, features)` for the calibrated frames (every
/// `stride`-th) of `seqs`; every frame passes through the refiner's stream.
fn each_calibration_frame(
    refiner: &mut Refiner,
    seqs: &[(Sequence, SequencePoses)],
    scores: &Dataset,
    stride: usize,
    mut each: impl FnMut(&Sequence, u32, &Features) -> Result<()>,
) -> Result<()> {
    for (seq, poses) in seqs {
        prepare_sequence(
            refiner,
            seq,
            poses,
            scores,
            stride,
            |frame, p| -> Result<()> {
                match p {
                    Some(Prepared::Features(f)) => each(seq, frame, &f),
                    _ => Ok(()),
                }
            },
        )?;
    }
    Ok(())
}

/// Every rule of the grid.
fn rules() -> Vec<SkipRule> {
    DISTANCE_GRID
        .iter()
        .flat_map(|&max_dist| {
            CONFIDENCE_GRID.iter().map(move |&min_confidence| SkipRule {
                min_confidence,
                max_dist,
            })
        })
        .collect()
}

pub fn run(args: Args) -> Result<()> {
    // A P2NET_CPU this CPU cannot run is refused before any work; the int8
    // pass below runs on the selected tier's kernel (AVX2 where there is
    // no AMX: seconds, not the portable kernel's minutes).
    p2net_cpu::selected()?;
    let config: LabelConfig = args.config.load()?;
    let q = config.num_classes();
    let which: Which = args.weights.into();
    let options = RefinerOptions {
        method: Method::P2net,
        weights: which,
        config: config.clone(),
        ..RefinerOptions::default()
    };
    let mut refiner = Refiner::load(Some(&args.model), options)
        .with_context(|| format!("--model {}", args.model.display()))?;
    let run_config = refiner
        .run_config()
        .context("internal: P²Net without a run")?
        .clone();
    let scorer = refiner.scorer();
    let net = scorer
        .network()
        .context("internal: P²Net without a network")?
        .fp32();
    let ids = match &args.sequences {
        Some(list) => p2net_kitti::parse_sequence_list(list)?,
        None => run_config.val_sequences.clone(),
    };
    anyhow::ensure!(
        !ids.is_empty(),
        "no sequences to calibrate on: the run has no validation sequences; give --sequences"
    );
    let ds = Dataset::open(&args.dataset).context("--dataset")?;
    let scores_ds = Dataset::open(&args.scores).context("--scores")?;
    let mut seqs = Vec::new();
    for id in &ids {
        seqs.push(preflight(&ds, &scores_ds, id, q, true)?);
    }
    let k = run_config.net.k;
    let classes = config.scored_classes();
    let ignore: Vec<bool> = (0..q).map(|c| config.is_ignored(c)).collect();
    let map = config.raw_to_train();
    let total: usize = seqs
        .iter()
        .map(|(s, _)| s.frames.len().div_ceil(args.frame_stride))
        .sum();
    let bar = progress(2 * total as u64, "calibrate");

    // Pass 1: the int8 activation ranges and the float32 reference labels
    // (kept, 2 bytes a point: the features are rebuilt in pass 2 rather
    // than kept at 4 * F bytes a point).
    let mut full = ConfusionMatrix::new(q);
    let mut ranges = ActivationRanges::zeros(net);
    let mut reference: Vec<Vec<u16>> = Vec::new();
    let (mut frames, mut points) = (0usize, 0u64);
    each_calibration_frame(
        &mut refiner,
        &seqs,
        &scores_ds,
        args.frame_stride,
        |seq, frame, f| {
            ranges.observe(net, &f.data, f.n)?;
            let probs = net.predict_proba(&f.data, f.n, f.cols)?;
            let refined = Scores::new(f.n, q, probs).argmax_among(&classes);
            let gt = ground_truth(seq, frame, f.n, &map)?;
            for (&r, &g) in refined.iter().zip(&gt) {
                full.add(r, g as usize);
            }
            reference.push(refined.iter().map(|&c| c as u16).collect());
            frames += 1;
            points += f.n as u64;
            bar.inc(1);
            Ok(())
        },
    )?;
    anyhow::ensure!(points > 0, "no points in {}", ids.join(","));

    // Pass 2: every rule with the int8 network as `--precision auto` runs
    // it (skipped points keep the segmenter's label, the others get
    // int8's), against the float32 labels of every point. Measuring the
    // rule with float32 instead promised 99.7 % of the labels on the
    // demo's validation frames while int8 with it kept 98.8 % on its test
    // frames: int8's own 0.7 % and the rule's add up.
    let int8 = p2net_models::QuantNet::int8(net, &ranges, Kernel::best(Reduced::Int8))?;
    let rules = rules();
    let mut with_rule: Vec<ConfusionMatrix> =
        rules.iter().map(|_| ConfusionMatrix::new(q)).collect();
    let mut skipped = vec![0u64; rules.len()];
    let mut changed = vec![0u64; rules.len()];
    let mut int8_changed = 0u64;
    let mut next = reference.iter();
    each_calibration_frame(
        &mut refiner,
        &seqs,
        &scores_ds,
        args.frame_stride,
        |seq, frame, f| {
            let fp32 = next
                .next()
                .filter(|r| r.len() == f.n)
                .context("internal: pass 2 saw other frames than pass 1")?;
            let probs = int8.predict_proba(&f.data, f.n, f.cols)?;
            let fast = Scores::new(f.n, q, probs).argmax_among(&classes);
            let own_at = f.own_block() + 1;
            let own_scores: Vec<f32> = (0..f.n)
                .flat_map(|i| f.row(i)[own_at..own_at + q].iter().copied())
                .collect();
            let own = Scores::new(f.n, q, own_scores).argmax_among(&classes);
            let gt = ground_truth(seq, frame, f.n, &map)?;
            for i in 0..f.n {
                let g = gt[i] as usize;
                let reference = fp32[i] as usize;
                int8_changed += (fast[i] != reference) as u64;
                let agreed = agreement(f.row(i), q, k);
                for (r, rule) in rules.iter().enumerate() {
                    let label = if rule.skips(agreed) {
                        skipped[r] += 1;
                        own[i]
                    } else {
                        fast[i]
                    };
                    changed[r] += (label != reference) as u64;
                    with_rule[r].add(label, g);
                }
            }
            bar.inc(1);
            Ok(())
        },
    )?;
    bar.finish_and_clear();
    let full_miou = full.report(&ignore).miou;
    let trials: Vec<SkipTrial> = rules
        .iter()
        .zip(&with_rule)
        .zip(skipped.iter().zip(&changed))
        .map(|((rule, conf), (&s, &c))| SkipTrial {
            rule: *rule,
            miou: conf.report(&ignore).miou,
            skipped: s as f64 / points as f64,
            agreement: 1.0 - c as f64 / points as f64,
        })
        .collect();
    let choice = SkipChoice::choose(
        full_miou,
        args.tolerance / 100.0,
        args.min_agreement,
        trials,
    );
    let weights_path = args.model.join(which.file_name());
    let cal = Calibration {
        p2net_version: P2NET_VERSION.to_string(),
        weights: which.file_name().to_string(),
        weights_checksum: file_checksum(&weights_path)?,
        sequences: ids.clone(),
        frames,
        points,
        ranges,
        int8_agreement: Some(1.0 - int8_changed as f64 / points as f64),
        skip: choice,
    };
    cal.save(&args.model)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&cal)?);
        return Ok(());
    }
    println!(
        "calibrated {} on {frames} frames ({points} points) of {} -> {}",
        which.file_name(),
        ids.join(","),
        Calibration::path(&args.model).display()
    );
    println!(
        "  int8: activation ranges of {} hidden layers; int8 gives {:.2} % of the labels as float32",
        cal.ranges.max.len(),
        100.0 * cal.int8_agreement.unwrap_or(f64::NAN)
    );
    match cal.skip.chosen() {
        Some(t) => println!(
            "  skip rule: {}; skips {:.1} % of points; with int8, {:.2} % of labels as float32 on every point, \
             mIoU {:.2} % vs {:.2} %",
            t.rule.describe(),
            100.0 * t.skipped,
            100.0 * t.agreement,
            100.0 * t.miou,
            100.0 * full_miou
        ),
        None => println!(
            "  skip rule: none keeps mIoU within {} points of {:.2} % and (with int8) {} of the labels; \
             --skip auto skips nothing",
            args.tolerance,
            100.0 * full_miou,
            args.min_agreement
        ),
    }
    Ok(())
}
