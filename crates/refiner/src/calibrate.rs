//! [`calibrate`]: what the fast inference settings need from data,
//! measured on a trained run's validation sequences and written to
//! `RUN/calibration.json` (`p2net calibrate`, `p2net.calibrate` in Python):
//! the activation range of every hidden channel (for int8) and the skip
//! rule (for `skip = auto`): the loosest of a grid that, with the int8
//! network on the points it does not skip, keeps validation mIoU within
//! `tolerance` of running every point through the float32 network and
//! leaves at least `min_agreement` of the labels as that network gives them.

use std::path::Path;

use p2net_infer::{
    ActivationRanges, CONFIDENCE_GRID, Calibration, DISTANCE_GRID, Kernel, P2NET_VERSION, QuantNet,
    Reduced, SkipChoice, SkipRule, SkipTrial, Which, agreement, file_checksum,
};
use p2net_kitti::{Dataset, LabelConfig, Scores, Sequence, SequencePoses};
use p2net_metrics::ConfusionMatrix;
use p2net_temporal::Features;

use crate::sequence::{ground_truth, preflight};
use crate::{Method, Prepared, Refiner, RefinerError, RefinerOptions, Result, prepare_sequence};

/// What [`calibrate`] measures on.
#[derive(Clone, Debug)]
pub struct CalibrateOptions {
    /// Which weights of the run.
    pub weights: Which,
    /// The sequences to calibrate on; `None`: the run's validation ones.
    pub sequences: Option<Vec<String>>,
    /// Every `frame_stride`-th frame (all frames still pass through the
    /// nearest-neighbour stream).
    pub frame_stride: usize,
    /// The skip rule may cost at most this many mIoU points (percent) ...
    pub tolerance: f64,
    /// ... and, with the int8 network, must leave at least this fraction of
    /// labels as the float32 network on every point gives them.
    pub min_agreement: f64,
    pub config: LabelConfig,
    /// Where the poses are read from, when not from the dataset's own
    /// (`--poses`).
    pub poses_at: Option<p2net_kitti::PosesAt>,
}

impl Default for CalibrateOptions {
    fn default() -> CalibrateOptions {
        CalibrateOptions {
            weights: Which::Best,
            sequences: None,
            frame_stride: 1,
            tolerance: 0.1,
            min_agreement: 0.998,
            config: LabelConfig::semantic_kitti(),
            poses_at: None,
        }
    }
}

/// What [`calibrate`] wrote, and the float32 network's mIoU (0..1) on the
/// calibration frames, which the skip rule was held to.
#[derive(Clone, Debug)]
pub struct Calibrated {
    pub calibration: Calibration,
    pub fp32_miou: f64,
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

fn option(what: &str, msg: impl Into<String>) -> RefinerError {
    RefinerError::Option {
        what: what.into(),
        msg: msg.into(),
    }
}

/// Calibrates the run `run_dir` on `dataset` (with labels) and the scores
/// under `scores`, writes `RUN/calibration.json` and returns it.
/// `progress(done, total)` is called after every frame of the two passes.
pub fn calibrate(
    run_dir: &Path,
    dataset: &Path,
    scores: &Path,
    options: &CalibrateOptions,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Calibrated> {
    if !(0.0..=100.0).contains(&options.tolerance) {
        return Err(option("tolerance", "must be 0..100 mIoU points"));
    }
    if !(0.0..=1.0).contains(&options.min_agreement) {
        return Err(option("min_agreement", "must be a fraction 0..1"));
    }
    // A P2NET_CPU this CPU cannot run is refused before any work; the int8
    // pass below runs on the selected tier's kernel (AVX2 where there is
    // no AMX: seconds, not the portable kernel's minutes).
    p2net_cpu::selected().map_err(|e| option("P2NET_CPU", e.to_string()))?;
    let config = &options.config;
    let q = config.num_classes();
    let which = options.weights;
    let stride = options.frame_stride.max(1);
    let mut refiner = Refiner::load(
        Some(run_dir),
        RefinerOptions {
            method: Method::P2net,
            weights: which,
            config: config.clone(),
            ..RefinerOptions::default()
        },
    )?;
    let run_config = refiner
        .run_config()
        .expect("a P²Net refiner has its run")
        .clone();
    let scorer = refiner.scorer();
    let net = scorer
        .network()
        .expect("a P²Net refiner has its network")
        .fp32();
    let ids = match &options.sequences {
        Some(ids) => ids.clone(),
        None => run_config.val_sequences.clone(),
    };
    if ids.is_empty() {
        return Err(option(
            "sequences",
            "no sequences to calibrate on: the run has no validation sequences; give some",
        ));
    }
    let mut ds = Dataset::open(dataset)?;
    ds.poses_at.clone_from(&options.poses_at);
    let scores_ds = Dataset::open(scores)?;
    let mut seqs = Vec::new();
    for id in &ids {
        seqs.push(preflight(&ds, &scores_ds, id, q, true)?);
    }
    let k = run_config.net.k;
    let classes = config.scored_classes();
    let ignore: Vec<bool> = (0..q).map(|c| config.is_ignored(c)).collect();
    let map = config.raw_to_train();
    let total: u64 = seqs
        .iter()
        .map(|(s, _)| s.frames.len().div_ceil(stride) as u64)
        .sum::<u64>()
        * 2;
    let mut done = 0u64;

    // Pass 1: the int8 activation ranges and the float32 reference labels
    // (kept, 2 bytes a point: the features are rebuilt in pass 2 rather
    // than kept at 4 * F bytes a point).
    let mut full = ConfusionMatrix::new(q);
    let mut ranges = ActivationRanges::zeros(net);
    let mut reference: Vec<Vec<u16>> = Vec::new();
    let (mut frames, mut points) = (0usize, 0u64);
    each_calibration_frame(&mut refiner, &seqs, &scores_ds, stride, |seq, frame, f| {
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
        done += 1;
        progress(done, total);
        Ok(())
    })?;
    if points == 0 {
        return Err(option(
            "sequences",
            format!("no points in {}", ids.join(",")),
        ));
    }

    // Pass 2: every rule with the int8 network as `--precision auto` runs
    // it (skipped points keep the segmenter's label, the others get
    // int8's), against the float32 labels of every point. Measuring the
    // rule with float32 instead promised 99.7 % of the labels on the
    // demo's validation frames while int8 with it kept 98.8 % on its test
    // frames: int8's own 0.7 % and the rule's add up.
    let int8 = QuantNet::int8(net, &ranges, Kernel::best(Reduced::Int8))?;
    let rules = rules();
    let mut with_rule: Vec<ConfusionMatrix> =
        rules.iter().map(|_| ConfusionMatrix::new(q)).collect();
    let mut skipped = vec![0u64; rules.len()];
    let mut changed = vec![0u64; rules.len()];
    let mut int8_changed = 0u64;
    let mut next = reference.iter();
    each_calibration_frame(&mut refiner, &seqs, &scores_ds, stride, |seq, frame, f| {
        let fp32 = next
            .next()
            .filter(|r| r.len() == f.n)
            .expect("pass 2 sees the frames of pass 1");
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
        done += 1;
        progress(done, total);
        Ok(())
    })?;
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
        options.tolerance / 100.0,
        options.min_agreement,
        trials,
    );
    let weights_path = run_dir.join(which.file_name());
    let calibration = Calibration {
        p2net_version: P2NET_VERSION.to_string(),
        weights: which.file_name().to_string(),
        weights_checksum: file_checksum(&weights_path)?,
        sequences: ids,
        frames,
        points,
        ranges,
        int8_agreement: Some(1.0 - int8_changed as f64 / points as f64),
        int8_activation_max: Some(p2net_infer::ACTIVATION_MAX),
        skip: choice,
    };
    calibration.save(run_dir)?;
    Ok(Calibrated {
        calibration,
        fp32_miou: full_miou,
    })
}
