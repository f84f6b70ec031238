//! P²Net on the training engine: a frame is a feature matrix and its labels
//! ([`TrainFrame`]), several frames of a step are stacked into one batch.

pub use crate::frame::{SoftTargets, TrainFrame};

use std::path::Path;
use std::sync::Arc;

use burn::nn::loss::CrossEntropyLossConfig;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Int, Tensor, TensorData};

use crate::FoldedNet;
use crate::ScoreHead;
use crate::engine::rundir::{self, RunConfig};
use crate::engine::{
    PointSampler, SourceError, TrainEvent, TrainSource, TrainSummary, Trainable, autodiff_step,
    train_run,
};
use crate::net::P2Net;
use crate::{Head, NetConfig};
use crate::{ModelError, Result};

/// Where P²Net's training frames come from (see [`TrainSource`]).
pub trait FrameSource: TrainSource<TrainFrame> {}
impl<S: TrainSource<TrainFrame>> FrameSource for S {}

impl Trainable for P2Net {
    type Net = NetConfig;
    type Batch = TrainFrame;

    fn init(net: &NetConfig, device: &Device, seed: u64) -> Result<P2Net> {
        P2Net::new(net, device, seed)
    }

    fn train_step(
        self,
        batch: TrainFrame,
        optim: &mut ModuleOptimizer,
        lr: f64,
        device: &Device,
    ) -> (P2Net, f64) {
        if device.clone().inner() == Device::flex() {
            return crate::mlp_step::step(self, &batch, optim, lr, device);
        }
        let x = Tensor::<2>::from_data(
            TensorData::new(batch.features.clone(), [batch.n, batch.cols]),
            device,
        );
        let loss = loss_of_outputs(self.forward(x), &batch, device);
        autodiff_step(loss, |grads| {
            let g = GradientsParams::from_grads(grads, &self);
            optim.step(lr, self, g)
        })
    }

    fn valid(&self) -> P2Net {
        burn::module::Module::valid(self)
    }

    fn to_safetensors(&self) -> std::result::Result<Vec<u8>, String> {
        rundir::module_to_safetensors(self)
    }

    fn state_bytes(&self) -> std::result::Result<Vec<u8>, String> {
        rundir::module_state_bytes(self)
    }

    fn load_state(self, bytes: Vec<u8>) -> std::result::Result<P2Net, String> {
        rundir::module_load_state(self, bytes)
    }
}

/// The training loss of the network's outputs `out` (`[n, width]`) on
/// `batch`, in burn tensors on `device` (any device, autodiff through it):
/// the head's logits ([`ScoreHead`]: direct, residual on the own scores'
/// logs, or a pool of the score groups' logs weighted by the outputs, plus
/// a correction), cross-entropy over the labelled rows with the run's class
/// weights, mixed with a teacher's soft targets. The CPU's hand-written step
/// (`mlp_step`) takes the same loss by hand; its tests compare the
/// gradients of the two.
pub(crate) fn loss_of_outputs(out: Tensor<2>, batch: &TrainFrame, device: &Device) -> Tensor<1> {
    let n = batch.n;
    // The logs of a feature column group's scores, a constant `[n, q]`.
    let log_scores = |column: usize, q: usize| {
        let mut p = vec![0.0f32; n * q];
        ScoreHead::Residual { column }.logits_in_place(
            &mut p,
            q,
            &batch.features,
            batch.cols,
            |r| r,
        );
        Tensor::<2>::from_data(TensorData::new(p, [n, q]), device)
    };
    let logits = match &batch.head {
        ScoreHead::Direct => out,
        ScoreHead::Residual { column } => {
            let q = out.dims()[1];
            out.add(log_scores(*column, q))
        }
        ScoreHead::Pool {
            columns,
            own,
            q,
            correction,
        } => {
            let q = *q;
            let mut logits = log_scores(columns[*own], q);
            for (j, &c) in columns.iter().enumerate() {
                let weight = out.clone().slice([0..n, j..j + 1]).repeat_dim(1, q);
                logits = logits.add(weight.mul(log_scores(c, q)));
            }
            if *correction {
                let g = columns.len();
                logits = logits.add(out.slice([0..n, g..g + q]));
            }
            logits
        }
    };
    let q = logits.dims()[1];
    let labels = Tensor::<1, Int>::from_data(
        TensorData::new(
            batch.labels.iter().map(|&l| l as i64).collect::<Vec<_>>(),
            [n],
        ),
        device,
    );
    let class_weights = batch.class_weights.as_ref().map(|w| w.to_vec());
    let hard = CrossEntropyLossConfig::new()
        .with_pad_tokens(Some(vec![0]))
        .with_weights(class_weights.clone())
        .init(device)
        .forward(logits.clone(), labels);
    let Some(soft) = &batch.soft else {
        return hard;
    };
    // sum_i w_i (-sum_c t_ic ln p_ic) / sum_i w_i over the labelled rows
    // (w_i: the row's class weight), mixed with the hard loss.
    let w: Vec<f32> = batch
        .labels
        .iter()
        .map(|&l| match (l, &class_weights) {
            (0, _) => 0.0,
            (l, Some(cw)) => cw[l as usize],
            (_, None) => 1.0,
        })
        .collect();
    let total: f32 = w.iter().sum();
    let w = Tensor::<2>::from_data(TensorData::new(w, [n, 1]), device);
    let t = Tensor::<2>::from_data(TensorData::new(soft.probs.clone(), [n, q]), device);
    let soft_loss = burn::tensor::activation::log_softmax(logits, 1)
        .mul(t)
        .sum_dim(1)
        .mul(w)
        .sum()
        .neg()
        .div_scalar(total.max(f32::MIN_POSITIVE));
    hard.mul_scalar(1.0 - soft.weight)
        .add(soft_loss.mul_scalar(soft.weight))
}

/// A caller's source, its frames checked against the network and reduced
/// to the sampled points (also where a source ignored the sampler).
struct Checked<'a> {
    inner: &'a dyn FrameSource,
    cols: usize,
    q: usize,
    class_weights: Option<Arc<[f32]>>,
    head: ScoreHead,
    augment: crate::ScoreAugment,
    layout: p2net_temporal::FeatureLayout,
}

impl TrainSource<TrainFrame> for Checked<'_> {
    fn num_frames(&self) -> usize {
        self.inner.num_frames()
    }

    fn load(
        &self,
        index: usize,
        sampler: &PointSampler,
    ) -> std::result::Result<TrainFrame, SourceError> {
        let frame = self.inner.load(index, sampler)?;
        let cols = self.cols;
        if frame.cols != cols {
            return Err(format!("{} feature columns, the network takes {cols}", frame.cols).into());
        }
        if frame.features.len() != frame.n * cols || frame.labels.len() != frame.n {
            return Err(format!(
                "{} floats and {} labels for {} points of {cols} columns",
                frame.features.len(),
                frame.labels.len(),
                frame.n
            )
            .into());
        }
        if let Some(&l) = frame.labels.iter().find(|&&l| l as usize >= self.q) {
            return Err(format!("train id {l} outside 0..{}", self.q).into());
        }
        let mut frame = sampler.apply(frame);
        // The sampler's seed is the frame's and the epoch's: other
        // perturbations every epoch, the same on a resumed run.
        self.augment.apply(
            &mut frame.features,
            frame.n,
            &self.layout,
            self.q,
            sampler.seed ^ 0xa9,
        );
        frame.class_weights = self.class_weights.clone();
        frame.head = self.head.clone();
        Ok(frame)
    }
}

/// Trains P²Net into `run_dir` with the engine (see [`crate::engine`]):
/// `validate(epoch, &folded_net)` gives the validation mIoU after every
/// epoch (the caller runs the official metric).
pub fn train(
    run_dir: &Path,
    config: &RunConfig,
    resume: bool,
    device: &Device,
    source: &dyn FrameSource,
    validate: &mut dyn FnMut(usize, &FoldedNet) -> std::result::Result<f64, SourceError>,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<TrainSummary> {
    config.net.validate()?;
    config.train.augment.validate()?;
    let class_weights = match &config.train.class_weights {
        None => None,
        Some(w) if w.len() == config.net.q && w.iter().all(|v| v.is_finite() && *v > 0.0) => {
            Some(Arc::from(w.as_slice()))
        }
        Some(w) => {
            return Err(ModelError::Input(format!(
                "class_weights: {} values for {} classes, each must be finite and above 0",
                w.len(),
                config.net.q
            )));
        }
    };
    let checked = Checked {
        inner: source,
        cols: config.net.input_dim(),
        q: config.net.q,
        class_weights,
        head: config.net.score_head(),
        augment: config.train.augment,
        layout: config.net.layout(),
    };
    // The correction weight each validation chose, by epoch.
    let mut chosen: Vec<(usize, f32)> = Vec::new();
    let mut validate_folded = |epoch: usize, net: &mut P2Net| {
        if config.net.head != Head::PoolResidual {
            return validate(epoch, &net.fold(&config.net));
        }
        let mut best: Option<(f64, f32, P2Net)> = None;
        for weight in Head::CORRECTION_WEIGHTS {
            let trial = net.with_correction_weight(&config.net, weight);
            let miou = validate(epoch, &trial.fold(&config.net))?;
            if miou.is_nan() {
                // No validation: the correction stays off (the weights
                // are smallest first, and the first is 0).
                debug_assert_eq!(weight, 0.0);
                *net = trial;
                return Ok(miou);
            }
            if best.as_ref().is_none_or(|(m, ..)| miou > *m) {
                best = Some((miou, weight, trial));
            }
        }
        let (miou, weight, trial) = best.expect("at least one weight");
        *net = trial;
        chosen.push((epoch, weight));
        Ok(miou)
    };
    let mut summary = train_run::<P2Net>(
        run_dir,
        config,
        resume,
        device,
        &checked,
        &mut validate_folded,
        on_event,
    )?;
    if config.net.head == Head::PoolResidual {
        // The best epoch's (the last validation of that epoch number:
        // the untrained network's comes first); unknown where that epoch
        // ran before a resume.
        summary.correction_weight = match (summary.best_miou, summary.best_epoch) {
            // No validation, or the untrained network kept: no correction.
            (None, _) | (Some(_), None) => Some(0.0),
            (Some(_), Some(b)) => chosen
                .iter()
                .rev()
                .find(|(epoch, _)| *epoch == b)
                .map(|&(_, w)| w),
        };
    }
    Ok(summary)
}
