//! A base segmenter on the training engine: the labelled frames of a
//! dataset are the source (each step one frame of `points` random points,
//! prepared for the network on the producer thread), validation is the
//! official mIoU on every point of the validation frames.

use std::path::{Path, PathBuf};

use burn::nn::loss::CrossEntropyLossConfig;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Int, Tensor, TensorData};
use p2net_kitti::{Dataset, LabelConfig, RawToTrain};
use p2net_metrics::ConfusionMatrix;

use crate::engine::rundir::TrainSettings;
use crate::engine::{
    Batch, PointSampler, SourceError, TrainEvent, TrainSource, TrainSummary, Trainable,
    autodiff_step, mix, train_run,
};
use crate::segmenters::arch::{ArchConfig, Net, Prepared, SegRunConfig};
use crate::segmenters::predict::{Segmenter, argmax_valid, frame_seed};
use crate::{ModelError, Result};

/// What [`train`] is asked to do.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub dataset: PathBuf,
    pub labels: LabelConfig,
    pub arch: ArchConfig,
    pub settings: TrainSettings,
    pub train_sequences: Vec<String>,
    pub val_sequences: Vec<String>,
    pub run_dir: PathBuf,
    /// Continue the run in `run_dir` after its last finished epoch.
    pub resume: bool,
}

/// What a call of [`train`] did: the engine's summary and the number of
/// validation frames.
#[derive(Clone, Debug)]
pub struct SegTrainSummary {
    pub run: TrainSummary,
    pub val_frames: usize,
}

/// `(sequence, frame)` of every frame with labels.
fn labelled_frames(ds: &Dataset, seqs: &[String], stride: usize) -> Result<Vec<(String, u32)>> {
    let mut out = Vec::new();
    for s in seqs {
        let seq = ds.sequence(s)?;
        if !seq.has_labels() {
            return Err(ModelError::Input(format!(
                "sequence {s} has no labels/ directory: cannot train or validate on it"
            )));
        }
        for &f in seq.frames.iter().step_by(stride.max(1)) {
            if seq.label_path(f).is_file() {
                out.push((s.clone(), f));
            }
        }
    }
    Ok(out)
}

/// A training frame: the sampled points prepared for the network and
/// their train ids.
pub struct Sample {
    prepared: Prepared,
    labels: Vec<i64>,
}

impl Batch for Sample {
    fn points(&self) -> usize {
        self.prepared.n
    }

    fn trainable(&self) -> bool {
        self.prepared.n >= 2 && self.labels.iter().any(|&l| l != 0)
    }

    fn concat(_: Vec<Sample>) -> std::result::Result<Sample, String> {
        // A frame is one batch: BatchNorm and PointNet's global feature are
        // per frame.
        Err("base segmenters train on one frame per step (--frames-per-step 1)".into())
    }
}

/// The labelled training frames of a dataset.
struct DatasetFrames<'a> {
    ds: &'a Dataset,
    lut: RawToTrain,
    arch: &'a ArchConfig,
    frames: &'a [(String, u32)],
}

impl TrainSource<Sample> for DatasetFrames<'_> {
    fn num_frames(&self) -> usize {
        self.frames.len()
    }

    fn load(
        &self,
        index: usize,
        sampler: &PointSampler,
    ) -> std::result::Result<Sample, SourceError> {
        let (seq, frame) = &self.frames[index];
        let s = self.ds.sequence(seq)?;
        let scan = s.read_scan(*frame)?;
        let gt = s.read_labels(*frame, scan.len())?;
        let keep = sampler
            .pick(scan.len())
            .unwrap_or_else(|| (0..scan.len()).collect());
        let xyz: Vec<[f32; 3]> = keep.iter().map(|&i| scan.xyz[i]).collect();
        let rem: Vec<f32> = keep.iter().map(|&i| scan.remission[i]).collect();
        let gt = self.lut.train_ids(&gt, &s.label_path(*frame))?;
        let labels = keep.iter().map(|&i| gt[i] as i64).collect();
        Ok(Sample {
            prepared: self.arch.prepare(&xyz, &rem),
            labels,
        })
    }
}

impl Trainable for Net {
    type Net = ArchConfig;
    type Batch = Sample;

    fn init(net: &ArchConfig, device: &Device, seed: u64) -> Result<Net> {
        Ok(net.init(device, mix(seed, 0x1417)))
    }

    fn train_step(
        self,
        batch: Sample,
        optim: &mut ModuleOptimizer,
        lr: f64,
        device: &Device,
    ) -> (Net, f64) {
        let n = batch.labels.len();
        let y = Tensor::<1, Int>::from_data(TensorData::new(batch.labels, [n]), device);
        let loss = CrossEntropyLossConfig::new()
            .with_pad_tokens(Some(vec![0]))
            .init(device)
            .forward(self.forward(&batch.prepared, device), y);
        autodiff_step(loss, |grads| Net::step(self, optim, lr, grads))
    }

    fn valid(&self) -> Net {
        Net::valid(self)
    }

    fn to_safetensors(&self) -> std::result::Result<Vec<u8>, String> {
        Net::to_safetensors(self)
    }

    fn state_bytes(&self) -> std::result::Result<Vec<u8>, String> {
        Net::state_bytes(self)
    }

    fn load_state(self, bytes: Vec<u8>) -> std::result::Result<Net, String> {
        Net::load_state(self, bytes)
    }
}

/// Official-metric mIoU (0..1) of `seg` on `frames` of `ds`, every point.
pub fn validate(
    seg: &Segmenter,
    ds: &Dataset,
    labels: &LabelConfig,
    frames: &[(String, u32)],
) -> Result<f64> {
    let q = labels.num_classes();
    let lut = labels.raw_to_train();
    let mut cm = ConfusionMatrix::new(q);
    for (s, f) in frames {
        let seq = ds.sequence(s)?;
        let scan = seq.read_scan(*f)?;
        let gt = seq.read_labels(*f, scan.len())?;
        let (scores, _) = seg.infer_frame(&scan, frame_seed(seg.run.train.seed, s, *f))?;
        let pred: Vec<u32> = argmax_valid(&scores).iter().map(|&c| c as u32).collect();
        let gt = lut.train_ids(&gt, &seq.label_path(*f))?;
        cm.add_all(&pred, &gt);
    }
    Ok(cm.report(&labels.learning_ignore).miou)
}

/// Trains a PointNet or PointNet++ into `opts.run_dir` on `device` (cpu
/// or cuda; the autodiff device is derived from it) with the engine (see
/// [`crate::engine`]). `resume` continues the run after its last finished
/// epoch; its `config.json` must match in everything but the number of
/// epochs. After each epoch: validation mIoU on every `val_stride`-th
/// frame of the validation sequences (all points).
pub fn train(
    opts: &TrainOptions,
    device: &Device,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<SegTrainSummary> {
    opts.arch.validate()?;
    let settings = &opts.settings;
    let q = opts.labels.num_classes();
    if opts.arch.q() != q {
        return Err(ModelError::Input(format!(
            "network for {} classes, label config has {q}",
            opts.arch.q()
        )));
    }
    let ds = Dataset::open(&opts.dataset)?;
    let train_frames = labelled_frames(&ds, &opts.train_sequences, 1)?;
    if train_frames.is_empty() {
        return Err(ModelError::Input("no labelled training frames".into()));
    }
    let val_frames = labelled_frames(&ds, &opts.val_sequences, settings.val_stride)?;
    let config = SegRunConfig {
        p2net_version: crate::P2NET_VERSION.to_string(),
        net: opts.arch.clone(),
        train: settings.clone(),
        label_config_fingerprint: opts.labels.fingerprint(),
        train_sequences: opts.train_sequences.clone(),
        val_sequences: opts.val_sequences.clone(),
        extra: serde_json::json!({ "dataset": opts.dataset.display().to_string() }),
    };
    let source = DatasetFrames {
        ds: &ds,
        lut: opts.labels.raw_to_train(),
        arch: &opts.arch,
        frames: &train_frames,
    };
    let plain = device.clone().inner();
    let mut validate_net =
        |_epoch: usize, net: &mut Net| -> std::result::Result<f64, SourceError> {
            if val_frames.is_empty() {
                return Ok(f64::NAN);
            }
            let seg = Segmenter::from_net(config.clone(), net.clone(), &plain);
            Ok(validate(&seg, &ds, &opts.labels, &val_frames)?)
        };
    let run = train_run::<Net>(
        &opts.run_dir,
        &config,
        opts.resume,
        device,
        &source,
        &mut validate_net,
        on_event,
    )?;
    Ok(SegTrainSummary {
        run,
        val_frames: val_frames.len(),
    })
}

/// Loads the run for inference after training (best weights).
pub fn load_trained(run_dir: &Path, labels: &LabelConfig, device: &Device) -> Result<Segmenter> {
    Segmenter::load(run_dir, crate::Which::Best, labels, device)
}
