//! Inference: per-frame class probabilities for every point, and whole
//! sequences written as SemanticKITTI score and prediction files.

use std::path::Path;
use std::time::Instant;

use burn::tensor::Device;
use p2net_kitti::{Dataset, LabelConfig, Scan, ScoreDtype, Scores, write_labels, write_scores};
use p2net_metrics::ConfusionMatrix;
use rayon::prelude::*;

use crate::engine::rundir::{CONFIG_FILE, Which};
use crate::engine::{mix, random_subset};
use crate::segmenters::arch::{self, Net, SegRunConfig};
use crate::segmenters::geom;
use crate::{ModelError, Result};

/// Wall time of the stages of one frame, seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameTiming {
    /// Drawing the random subset (frames larger than the network input).
    pub sample: f64,
    /// Building the input; for PointNet++ also FPS, ball queries and 3-NN
    /// interpolation weights.
    pub prepare: f64,
    /// The network forward pass and softmax.
    pub network: f64,
    /// Giving every other point the scores of its nearest subset point.
    pub spread: f64,
}

impl FrameTiming {
    pub fn total(&self) -> f64 {
        self.sample + self.prepare + self.network + self.spread
    }

    pub fn add(&mut self, o: &FrameTiming) {
        self.sample += o.sample;
        self.prepare += o.prepare;
        self.network += o.network;
        self.spread += o.spread;
    }
}

/// A trained base segmenter ready for inference (no autodiff, BatchNorm
/// with running statistics).
pub struct Segmenter {
    pub run: SegRunConfig,
    net: Net,
    device: Device,
    /// Points the network takes per frame (the training `--points` unless
    /// changed with [`Segmenter::with_points`]).
    pub points: usize,
}

/// Row-wise softmax of `n x q` logits, in place, in parallel.
pub(crate) fn softmax_rows(data: &mut [f32], q: usize) {
    const ROWS: usize = 1024;
    data.par_chunks_mut(ROWS * q.max(1))
        .for_each(|block| p2net_infer::softmax_rows(block, q));
}

impl Segmenter {
    /// Loads `RUN/config.json` and the chosen weights; refuses a run
    /// trained for another number of classes or label configuration.
    pub fn load(
        run_dir: &Path,
        which: Which,
        labels: &LabelConfig,
        device: &Device,
    ) -> Result<Segmenter> {
        let run = arch::load_run_config(run_dir)?;
        run.check_compatible(
            &run_dir.join(CONFIG_FILE),
            labels.num_classes(),
            &labels.fingerprint(),
        )?;
        let plain = device.clone().inner();
        let net = arch::load_weights(&run.net, &run_dir.join(which.file_name()), &plain)?;
        Ok(Segmenter::from_net(run, net, &plain))
    }

    pub(crate) fn from_net(run: SegRunConfig, net: Net, device: &Device) -> Segmenter {
        let points = run.train.points;
        Segmenter {
            run,
            net: net.valid(),
            device: device.clone().inner(),
            points,
        }
    }

    /// A freshly initialised (untrained) network of shape `arch`, for
    /// timing: the cost of a forward pass does not depend on the weights.
    pub fn untrained(arch: &arch::ArchConfig, device: &Device) -> Segmenter {
        let plain = device.clone().inner();
        let run = SegRunConfig {
            p2net_version: crate::P2NET_VERSION.to_string(),
            net: arch.clone(),
            train: crate::TrainSettings::paper(arch.name()),
            label_config_fingerprint: String::new(),
            train_sequences: Vec::new(),
            val_sequences: Vec::new(),
            extra: serde_json::Value::Null,
        };
        let net = arch.init(&plain, 0);
        Segmenter::from_net(run, net, &plain)
    }

    pub fn with_points(mut self, points: usize) -> Segmenter {
        self.points = points.max(1);
        self
    }

    pub fn q(&self) -> usize {
        self.run.net.q()
    }

    pub fn arch(&self) -> &'static str {
        self.run.net.name()
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Softmax probabilities (`n x q`, row-major) of exactly these points,
    /// as one network input.
    pub fn probabilities(&self, xyz: &[[f32; 3]], remission: &[f32]) -> Vec<f32> {
        let p = self.run.net.prepare(xyz, remission);
        self.run_prepared(&p)
    }

    fn run_prepared(&self, p: &arch::Prepared) -> Vec<f32> {
        let logits = self.net.forward(p, &self.device);
        let mut data = logits
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("float logits");
        softmax_rows(&mut data, self.q());
        data
    }

    /// Scores for every point of a scan: the network runs on a random
    /// subset of [`Segmenter::points`] points (drawn from `seed`; all points
    /// if the scan has no more), every other point takes the scores of its
    /// nearest subset point (exact search).
    pub fn infer_frame(&self, scan: &Scan, seed: u64) -> Result<(Scores, FrameTiming)> {
        let n = scan.len();
        let q = self.q();
        if n == 0 {
            return Ok((Scores::new(0, q, Vec::new()), FrameTiming::default()));
        }
        let mut t = FrameTiming::default();
        let t0 = Instant::now();
        let subset = random_subset(n, self.points, seed);
        let (xyz, rem): (Vec<[f32; 3]>, Vec<f32>) = subset
            .iter()
            .map(|&i| (scan.xyz[i as usize], scan.remission[i as usize]))
            .unzip();
        t.sample = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let p = self.run.net.prepare(&xyz, &rem);
        t.prepare = t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        let probs = self.run_prepared(&p);
        t.network = t2.elapsed().as_secs_f64();
        if subset.len() == n {
            return Ok((Scores::new(n, q, probs), t));
        }
        let t3 = Instant::now();
        let nearest = geom::nearest_indices(&xyz, &scan.xyz);
        let mut data = vec![0f32; n * q];
        data.par_chunks_mut(q)
            .zip(nearest.par_iter())
            .for_each(|(row, &j)| {
                let j = j as usize;
                row.copy_from_slice(&probs[j * q..(j + 1) * q]);
            });
        // A subset point keeps its own scores even where a duplicate point
        // was found first.
        for (k, &i) in subset.iter().enumerate() {
            let i = i as usize;
            data[i * q..(i + 1) * q].copy_from_slice(&probs[k * q..(k + 1) * q]);
        }
        t.spread = t3.elapsed().as_secs_f64();
        Ok((Scores::new(n, q, data), t))
    }
}

/// Train ids 1..q-1 with the highest score per point (train id 0,
/// unlabeled, is never predicted).
pub fn argmax_valid(scores: &Scores) -> Vec<usize> {
    let classes: Vec<usize> = (1..scores.q).collect();
    scores.argmax_among(&classes)
}

/// The seed of the random subset of a frame at inference.
pub fn frame_seed(run_seed: u64, seq: &str, frame: u32) -> u64 {
    let s: u64 = seq.bytes().fold(0u64, |h, b| mix(h, b as u64));
    mix(mix(run_seed ^ 0x5EED, s), frame as u64)
}

/// What [`predict_sequence`] did.
#[derive(Clone, Debug)]
pub struct PredictSummary {
    pub sequence: String,
    pub frames: usize,
    pub points: u64,
    /// Summed stage times of all frames.
    pub timing: FrameTiming,
    /// Wall time including reading and writing.
    pub seconds: f64,
    /// Predictions against ground truth (train ids), if the sequence has
    /// labels.
    pub confusion: Option<ConfusionMatrix>,
}

/// Scores for every frame of sequence `seq` of `dataset`, written to
/// `out/sequences/XX/scores/NNNNNN.npy` (`N x q`, rows summing to 1) and
/// `out/sequences/XX/predictions/NNNNNN.label` (raw ids via
/// `learning_map_inv` of the argmax over train ids 1..q-1), atomically.
/// `on_frame` is called after each frame.
pub fn predict_sequence(
    seg: &Segmenter,
    dataset: &Dataset,
    seq: &str,
    out: &Dataset,
    dtype: ScoreDtype,
    labels: &LabelConfig,
    on_frame: &mut dyn FnMut(u32),
) -> Result<PredictSummary> {
    let q = labels.num_classes();
    if q != seg.q() {
        return Err(ModelError::Input(format!(
            "the model gives {} classes, the label config has {q}",
            seg.q()
        )));
    }
    let t0 = Instant::now();
    let sequence = dataset.sequence(seq)?;
    let has_labels = sequence.has_labels();
    let lut = labels.raw_to_train();
    let mut confusion = has_labels.then(|| ConfusionMatrix::new(q));
    let mut timing = FrameTiming::default();
    let mut points = 0u64;
    for &frame in &sequence.frames {
        let scan = sequence.read_scan(frame)?;
        let (scores, t) = seg.infer_frame(&scan, frame_seed(seg.run.train.seed, seq, frame))?;
        timing.add(&t);
        points += scan.len() as u64;
        let pred = argmax_valid(&scores);
        let raw: Vec<u32> = pred.iter().map(|&c| labels.train_to_raw(c)).collect();
        write_scores(&out.frame_path(seq, "scores", frame, "npy"), &scores, dtype)?;
        write_labels(&out.frame_path(seq, "predictions", frame, "label"), &raw)?;
        if let Some(cm) = confusion.as_mut()
            && sequence.label_path(frame).is_file()
        {
            let gt = sequence.read_labels(frame, scan.len())?;
            let gt = lut.train_ids(&gt, &sequence.label_path(frame))?;
            let pred: Vec<u32> = pred.iter().map(|&c| c as u32).collect();
            cm.add_all(&pred, &gt);
        }
        on_frame(frame);
    }
    Ok(PredictSummary {
        sequence: seq.to_string(),
        frames: sequence.frames.len(),
        points,
        timing,
        seconds: t0.elapsed().as_secs_f64(),
        confusion,
    })
}
