//! The training engine: one implementation of a training run for every
//! network (P²Net, PointNet, PointNet++), which plugs in through
//! [`Trainable`] and feeds it through a [`TrainSource`].
//!
//! A run: Adam (burn's defaults), the network's loss on one batch per step
//! (`frames_per_step` frames of `points` sampled points each; 1 frame = the
//! paper), learning rate `lr * lr_decay^epoch`, the frames in a seeded
//! shuffled order per epoch, a producer thread building the batches ahead of
//! the network (`prefetch` deep), and after every epoch the caller's
//! validation (the official metric), `last.safetensors`, `best.safetensors`
//! (best validation mIoU so far), `state/`, `metrics.csv` and last
//! `state/progress.json` (the commit point), each written atomically
//! ([`rundir`]). Frame order and point samples derive from (seed, epoch,
//! frame position) and initial weights from the seed, so a resumed run is
//! bit-identical to an uninterrupted one on the CPU (tested). Before the
//! first step a throwaway warm-up on a fresh network times one step and
//! gives the estimate of an epoch and of the run ([`TrainEvent::Estimate`]).

pub mod rundir;

use std::path::Path;
use std::sync::mpsc;
use std::time::Instant;

use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::{Device, Gradients, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{ModelError, Result};
use rundir::{
    CONFIG_FILE, LAST_WEIGHTS, METRICS_FILE, NetShape, Progress, RunConfig, STATE_MODEL,
    STATE_OPTIM, STATE_PROGRESS, state_path,
};

/// Errors of a caller's frame source and validation.
pub type SourceError = Box<dyn std::error::Error + Send + Sync>;

/// A network the engine trains: built from its shape and a seed, a loss on
/// one batch, an optimizer step, and its weights and training state as bytes.
pub trait Trainable: Sized {
    type Net: NetShape;
    /// One step's input, built on the producer thread.
    type Batch: Batch;
    /// A freshly initialised network on `device`, the same for the same seed.
    fn init(net: &Self::Net, device: &Device, seed: u64) -> Result<Self>;
    /// One optimizer step on `batch` at learning rate `lr` (on the autodiff
    /// `device`); the network after it and the batch's training loss
    /// (cross-entropy, train id 0 ignored). [`autodiff_step`] does it with
    /// burn's autodiff.
    fn train_step(
        self,
        batch: Self::Batch,
        optim: &mut ModuleOptimizer,
        lr: f64,
        device: &Device,
    ) -> (Self, f64);
    /// The inference form (no autodiff; BatchNorm running statistics
    /// brought up to date), which validation and the weight files see.
    fn valid(&self) -> Self;
    fn to_safetensors(&self) -> std::result::Result<Vec<u8>, String>;
    fn state_bytes(&self) -> std::result::Result<Vec<u8>, String>;
    fn load_state(self, bytes: Vec<u8>) -> std::result::Result<Self, String>;
}

/// A step through burn's autodiff: `loss` is the batch's scalar loss,
/// `step` applies the optimizer to the gradients.
pub fn autodiff_step<T>(loss: Tensor<1>, step: impl FnOnce(Gradients) -> T) -> (T, f64) {
    let value = loss.clone().into_scalar::<f32>() as f64;
    (step(loss.backward()), value)
}

/// One step's input.
pub trait Batch: Send + Sized {
    /// Points that pass through the network.
    fn points(&self) -> usize;
    /// Whether the batch can train: at least 2 points, one of them labelled.
    fn trainable(&self) -> bool;
    /// One batch of several frames (`frames_per_step > 1`).
    fn concat(parts: Vec<Self>) -> std::result::Result<Self, String>;
}

/// Which points of a frame one step uses: `points` drawn at random without
/// replacement (all if the frame has fewer), reproducibly from `seed`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PointSampler {
    pub points: usize,
    pub seed: u64,
}

impl PointSampler {
    /// Sorted indices of the points to keep of a frame of `n` points, or
    /// `None` for all of them. A source may build features only for these.
    pub fn pick(&self, n: usize) -> Option<Vec<usize>> {
        if n <= self.points {
            return None;
        }
        Some(
            random_subset(n, self.points, self.seed)
                .into_iter()
                .map(|i| i as usize)
                .collect(),
        )
    }
}

/// `k` distinct indices of `0..n` drawn reproducibly from `seed`, sorted
/// (all of them if `k >= n`).
pub fn random_subset(n: usize, k: usize, seed: u64) -> Vec<u32> {
    if k >= n {
        return (0..n as u32).collect();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut idx: Vec<u32> = (0..n as u32).collect();
    for i in 0..k {
        let j = rng.random_range(i..n);
        idx.swap(i, j);
    }
    idx.truncate(k);
    idx.sort_unstable();
    idx
}

/// Where training frames come from. `load` runs on the producer thread,
/// ahead of the network, so building inputs overlaps with the network step.
/// A source should keep only `sampler.pick(n)` of a frame's points.
pub trait TrainSource<B>: Sync {
    fn num_frames(&self) -> usize;
    fn load(&self, index: usize, sampler: &PointSampler) -> std::result::Result<B, SourceError>;
}

/// One finished epoch, as in `metrics.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochReport {
    pub epoch: usize,
    /// Mean training loss over the epoch's steps.
    pub loss: f64,
    pub lr: f64,
    /// Validation mIoU (official metric, 0..1); NaN without validation.
    pub val_miou: f64,
    /// Wall time of the epoch, validation included.
    pub seconds: f64,
    /// Wall time of the validation alone.
    pub val_seconds: f64,
    /// Whether this epoch became `best.safetensors`.
    pub best: bool,
    /// Steps skipped because their batch had no labelled point.
    pub skipped: usize,
    /// Training points per second of the epoch's steps (validation and
    /// waiting for the producer excluded).
    pub points_per_s: f64,
    /// The training multiply-adds per second (3 x the forward pass's) over
    /// the matmul rate measured at the start of the run, where the network
    /// counts its multiply-adds.
    pub matmul_fraction: Option<f64>,
}

/// The warm-up's estimate, before the first step.
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    pub seconds_per_step: f64,
    pub steps_per_epoch: usize,
    /// Training steps of one epoch (validation not included).
    pub epoch_seconds: f64,
    /// Epochs still to run in this call.
    pub epochs: usize,
    pub total_seconds: f64,
    /// The device's matmul rate measured now (GFLOP/s).
    pub matmul_gflops: f64,
}

/// Progress events for a caller's progress bar.
#[derive(Debug)]
pub enum TrainEvent<'a> {
    Estimate(&'a Estimate),
    Step {
        epoch: usize,
        step: usize,
        steps: usize,
        loss: f64,
    },
    Validating {
        epoch: usize,
    },
    /// The untrained network's validation mIoU, the baseline every epoch
    /// must beat to become `best.safetensors` (see
    /// [`rundir::NetShape::initial_is_baseline`]).
    Initial {
        val_miou: f64,
    },
    Epoch(&'a EpochReport),
}

/// What a call of [`train_run`] did.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// The epoch this call started at (0, or where a resumed run stood).
    pub start_epoch: usize,
    pub reports: Vec<EpochReport>,
    pub best_epoch: Option<usize>,
    /// `None` for a run without validation (its best epoch is its last).
    pub best_miou: Option<f64>,
    /// The untrained network's validation mIoU where it is a baseline
    /// ([`TrainEvent::Initial`]); with `best_epoch` `None` and a finite
    /// `best_miou`, no epoch beat it and `best.safetensors` is the
    /// untrained network.
    pub initial_miou: Option<f64>,
    /// Training frames per epoch.
    pub train_frames: usize,
    /// A P²Net with a pool-residual head: the correction weight of
    /// `best.safetensors` where this call chose it (set by
    /// P²Net's `train`; `None` elsewhere).
    pub correction_weight: Option<f32>,
}

/// splitmix64 of a combination of two numbers: distinct streams per
/// (seed, epoch, frame).
pub fn mix(a: u64, b: u64) -> u64 {
    let mut z = a
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(b)
        .wrapping_add(0x6A09_E667_F3BC_C909);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The frame order of `epoch` (a seeded shuffle, the same on resume).
pub(crate) fn epoch_order(seed: u64, epoch: usize, frames: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..frames).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(seed, epoch as u64)));
    order
}

/// The points of the frame at `position` of an epoch's order.
pub(crate) fn sampler_for(seed: u64, epoch: usize, position: usize, points: usize) -> PointSampler {
    PointSampler {
        points,
        seed: mix(mix(seed, epoch as u64 + 0x1000), position as u64),
    }
}

/// The best validation mIoU, `None` where there was no validation (NaN).
fn validated(best: Option<f64>) -> Option<f64> {
    best.filter(|m| !m.is_nan())
}

fn is_better(miou: f64, best: Option<f64>) -> bool {
    match best {
        None => true,
        // A run without validation (NaN) keeps its last epoch as the best.
        Some(b) => miou > b || !b.is_finite(),
    }
}

/// Opens or starts the run in `run_dir`.
///
/// - `resume = false`: `run_dir` must not hold a run yet (`config.json`);
///   writes `config.json` first.
/// - `resume = true`: `run_dir/config.json` must match `config` in
///   everything but the number of epochs (and prefetch, validation stride,
///   `extra`); a mismatch is refused naming the file. Returns the progress
///   and, where an epoch finished, the model and optimizer of that epoch.
fn open_run<T: Trainable>(
    run_dir: &Path,
    config: &RunConfig<T::Net>,
    resume: bool,
    mut model: T,
    mut optim: ModuleOptimizer,
) -> Result<(Progress, T, ModuleOptimizer)> {
    let config_path = run_dir.join(CONFIG_FILE);
    let progress_path = state_path(run_dir, STATE_PROGRESS);
    let mut progress = Progress {
        epochs_done: 0,
        best_epoch: None,
        best_miou: None,
        initial_miou: None,
    };
    if resume {
        let on_disk: RunConfig<T::Net> = rundir::load_config(run_dir)?;
        on_disk.check_resumable(&config_path, config)?;
        if progress_path.is_file() {
            progress = rundir::read_json(&progress_path)?;
            let p = resume_state(run_dir, STATE_MODEL, progress.epochs_done);
            let bytes = std::fs::read(&p).map_err(|e| ModelError::io(&p, e))?;
            model = model.load_state(bytes).map_err(|e| {
                ModelError::bad_format(&p, format!("model state does not fit: {e}"))
            })?;
            let p = resume_state(run_dir, STATE_OPTIM, progress.epochs_done);
            optim = rundir::load_optim(optim, &p)?;
        }
        // The stored config takes the new number of epochs.
        rundir::write_json(&config_path, config)?;
    } else {
        if config_path.exists() {
            return Err(ModelError::bad_argument(
                &config_path,
                "a run already exists here; use --resume to continue it or pick another --out",
            ));
        }
        std::fs::create_dir_all(run_dir).map_err(|e| ModelError::io(run_dir, e))?;
        rundir::write_json(&config_path, config)?;
    }
    Ok((progress, model, optim))
}

/// A network's weights as canonical safetensors (the same weights give
/// the same bytes), written atomically.
fn save_weights<T: Trainable>(net: &T, path: &Path) -> Result<()> {
    let bytes = net
        .to_safetensors()
        .map_err(|e| ModelError::write(path, format!("cannot serialise weights: {e}")))?;
    let bytes = p2net_kitti::canonical_safetensors(path, &bytes)?;
    p2net_kitti::atomic_write_bytes(path, &bytes)?;
    Ok(())
}

/// The weights and state of a finished epoch, then `metrics.csv`, then
/// `progress.json` last.
fn commit_epoch<T: Trainable>(
    run_dir: &Path,
    model: &T,
    valid: &T,
    optim: &ModuleOptimizer,
    best: bool,
    rows: &[String],
    progress: &Progress,
) -> Result<()> {
    save_weights(valid, &run_dir.join(LAST_WEIGHTS))?;
    if best {
        save_weights(valid, &run_dir.join(rundir::BEST_WEIGHTS))?;
    }
    let done = progress.epochs_done;
    let sp = epoch_state(run_dir, STATE_MODEL, done);
    let bytes = model
        .state_bytes()
        .map_err(|e| ModelError::write(&sp, format!("cannot serialise model state: {e}")))?;
    p2net_kitti::atomic_write_bytes(&sp, &bytes)?;
    rundir::save_optim(optim, &epoch_state(run_dir, STATE_OPTIM, done))?;
    rundir::write_metrics(&run_dir.join(METRICS_FILE), rows)?;
    rundir::write_json(&state_path(run_dir, STATE_PROGRESS), progress)?;
    // Only now is the previous epoch's state unused; a failure to remove it
    // costs disk space, not correctness.
    if let Some(previous) = done.checked_sub(1) {
        for name in [STATE_MODEL, STATE_OPTIM] {
            let _ = std::fs::remove_file(epoch_state(run_dir, name, previous));
        }
    }
    Ok(())
}

/// `state/NAME` of the run after `epochs_done` epochs (`model.3.bpk`). The
/// state files carry the epoch so that a kill between writing them and
/// `progress.json` leaves the state that progress names intact: one
/// unnamed file would already hold the next epoch's model beside the
/// previous epoch's optimizer, and a resume would differ from an
/// uninterrupted run.
fn epoch_state(run_dir: &Path, name: &str, epochs_done: usize) -> std::path::PathBuf {
    let (stem, ext) = name.rsplit_once('.').unwrap_or((name, ""));
    state_path(run_dir, &format!("{stem}.{epochs_done}.{ext}"))
}

/// The state file to resume from: [`epoch_state`], or `state/NAME` in a
/// run written before the epoch was in the name.
fn resume_state(run_dir: &Path, name: &str, epochs_done: usize) -> std::path::PathBuf {
    let tagged = epoch_state(run_dir, name, epochs_done);
    let old = state_path(run_dir, name);
    if !tagged.exists() && old.is_file() {
        return old;
    }
    tagged
}

/// The batch of one step: the frames at `positions` of the epoch's order,
/// concatenated when there are several.
fn load_step<T: Trainable>(
    source: &dyn TrainSource<T::Batch>,
    order: &[usize],
    positions: std::ops::Range<usize>,
    seed: u64,
    epoch: usize,
    points: usize,
) -> Result<T::Batch> {
    let mut parts = Vec::with_capacity(positions.len());
    for pos in positions {
        let index = order[pos];
        let sampler = sampler_for(seed, epoch, pos, points);
        parts.push(
            source
                .load(index, &sampler)
                .map_err(|source| ModelError::Source { index, source })?,
        );
    }
    if parts.len() == 1 {
        Ok(parts.pop().expect("one part"))
    } else {
        T::Batch::concat(parts).map_err(ModelError::Input)
    }
}

/// Times one step of a fresh network (its own BatchNorm state and
/// optimizer, so the run itself is untouched) on the first batch, after
/// one untimed step; and the matmul rate.
fn warm_up<T: Trainable>(
    config: &RunConfig<T::Net>,
    source: &dyn TrainSource<T::Batch>,
    ad_device: &Device,
    start_epoch: usize,
    steps_per_epoch: usize,
) -> Result<Estimate> {
    let s = &config.train;
    let frames = source.num_frames();
    let order = epoch_order(s.seed, start_epoch, frames);
    let fps = s.frames_per_step.max(1);
    let mut model = T::init(&config.net, ad_device, s.seed ^ 0x5741_524D)?;
    let mut optim = AdamConfig::new().init();
    let mut seconds = f64::NAN;
    for rep in 0..2 {
        let t = Instant::now();
        let batch = load_step::<T>(
            source,
            &order,
            0..fps.min(frames),
            s.seed,
            start_epoch,
            s.points,
        )?;
        let load = t.elapsed().as_secs_f64();
        if !batch.trainable() {
            break;
        }
        let t = Instant::now();
        model = model.train_step(batch, &mut optim, s.lr, ad_device).0;
        if rep == 1 {
            // The producer thread builds the next batch during a step.
            seconds = t.elapsed().as_secs_f64().max(load);
        }
    }
    let matmul_gflops = crate::measure_matmul_gflops(ad_device, 4096, 512, 512, 2);
    let epochs = s.epochs.saturating_sub(start_epoch);
    let epoch_seconds = seconds * steps_per_epoch as f64;
    Ok(Estimate {
        seconds_per_step: seconds,
        steps_per_epoch,
        epoch_seconds,
        epochs,
        total_seconds: epoch_seconds * epochs as f64,
        matmul_gflops,
    })
}

/// Trains a network into `run_dir` (see the module docs). `validate(epoch,
/// net)` gives the validation mIoU of the inference form of the network
/// after each epoch (NaN for none); it may also settle what validation
/// chooses in `net` (a P²Net's correction weight), which is then the form
/// saved.
pub fn train_run<T: Trainable>(
    run_dir: &Path,
    config: &RunConfig<T::Net>,
    resume: bool,
    device: &Device,
    source: &dyn TrainSource<T::Batch>,
    validate: &mut dyn FnMut(usize, &mut T) -> std::result::Result<f64, SourceError>,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<TrainSummary> {
    config.net.check()?;
    let s = &config.train;
    if s.points == 0 || s.epochs == 0 || s.frames_per_step == 0 {
        return Err(ModelError::Input(
            "--points, --epochs and --frames-per-step must be at least 1".into(),
        ));
    }
    let frames = source.num_frames();
    if frames == 0 {
        return Err(ModelError::Input("no training frames".into()));
    }
    let ad_device = device.clone().inner().autodiff();
    let model = T::init(&config.net, &ad_device, s.seed)?;
    let (mut progress, mut model, mut optim) =
        open_run(run_dir, config, resume, model, AdamConfig::new().init())?;
    let metrics_path = run_dir.join(METRICS_FILE);
    let mut rows = rundir::read_metrics_rows(&metrics_path, progress.epochs_done)?;
    let start_epoch = progress.epochs_done;
    let mut summary = TrainSummary {
        start_epoch,
        reports: Vec::new(),
        best_epoch: progress.best_epoch,
        best_miou: validated(progress.best_miou),
        initial_miou: progress.initial_miou,
        train_frames: frames,
        correction_weight: None,
    };
    if start_epoch >= s.epochs {
        return Ok(summary);
    }
    if start_epoch == 0 && config.net.initial_is_baseline() {
        on_event(TrainEvent::Validating { epoch: 0 });
        let mut valid = model.valid();
        let val_miou = validate(0, &mut valid)
            .map_err(|source| ModelError::Validation { epoch: 0, source })?;
        if val_miou.is_finite() {
            save_weights(&valid, &run_dir.join(rundir::BEST_WEIGHTS))?;
            progress.best_miou = Some(val_miou);
            progress.initial_miou = Some(val_miou);
            summary.best_miou = Some(val_miou);
            summary.initial_miou = Some(val_miou);
            on_event(TrainEvent::Initial { val_miou });
        }
    }
    let fps = s.frames_per_step;
    let steps = s.steps_per_epoch(frames);
    let estimate = warm_up::<T>(config, source, &ad_device, start_epoch, steps)?;
    on_event(TrainEvent::Estimate(&estimate));
    let train_flops_per_point = config.net.macs_per_point().map(|m| 6.0 * m as f64);

    std::thread::scope(|scope| -> Result<TrainSummary> {
        let (tx, rx) = mpsc::sync_channel::<Result<T::Batch>>(s.prefetch.max(1));
        let (seed, points, epochs) = (s.seed, s.points, s.epochs);
        scope.spawn(move || {
            for epoch in start_epoch..epochs {
                let order = epoch_order(seed, epoch, frames);
                for step in 0..steps {
                    let positions = step * fps..((step + 1) * fps).min(frames);
                    let batch = load_step::<T>(source, &order, positions, seed, epoch, points);
                    if tx.send(batch).is_err() {
                        return;
                    }
                }
            }
        });

        for epoch in start_epoch..s.epochs {
            let t0 = Instant::now();
            let lr = s.lr_at(epoch);
            let (mut loss_sum, mut loss_n, mut skipped) = (0.0f64, 0usize, 0usize);
            let (mut step_seconds, mut step_points) = (0.0f64, 0usize);
            for step in 0..steps {
                let batch = rx
                    .recv()
                    .map_err(|_| ModelError::Input("frame producer stopped".into()))??;
                if !batch.trainable() {
                    skipped += 1;
                    continue;
                }
                let t = Instant::now();
                let n = batch.points();
                let (next, loss_value) = model.train_step(batch, &mut optim, lr, &ad_device);
                model = next;
                step_seconds += t.elapsed().as_secs_f64();
                step_points += n;
                loss_sum += loss_value;
                loss_n += 1;
                on_event(TrainEvent::Step {
                    epoch,
                    step,
                    steps,
                    loss: loss_value,
                });
            }
            let loss = if loss_n > 0 {
                loss_sum / loss_n as f64
            } else {
                f64::NAN
            };
            on_event(TrainEvent::Validating { epoch });
            let tv = Instant::now();
            let mut valid = model.valid();
            let val_miou = validate(epoch, &mut valid)
                .map_err(|source| ModelError::Validation { epoch, source })?;
            let val_seconds = tv.elapsed().as_secs_f64();
            let best = is_better(val_miou, progress.best_miou);
            if best {
                progress.best_epoch = Some(epoch);
                progress.best_miou = Some(val_miou);
            }
            let seconds = t0.elapsed().as_secs_f64();
            let points_per_s = step_points as f64 / step_seconds.max(1e-9);
            let matmul_fraction =
                train_flops_per_point.map(|f| f * points_per_s / (estimate.matmul_gflops * 1e9));
            rows.push(format!(
                "{epoch},{loss:.6},{lr:.6e},{val_miou:.6},{seconds:.3},{points_per_s:.1},{}",
                matmul_fraction
                    .map(|f| format!("{f:.4}"))
                    .unwrap_or_default()
            ));
            progress.epochs_done = epoch + 1;
            commit_epoch(run_dir, &model, &valid, &optim, best, &rows, &progress)?;

            let report = EpochReport {
                epoch,
                loss,
                lr,
                val_miou,
                seconds,
                val_seconds,
                best,
                skipped,
                points_per_s,
                matmul_fraction,
            };
            on_event(TrainEvent::Epoch(&report));
            summary.reports.push(report);
            summary.best_epoch = progress.best_epoch;
            summary.best_miou = validated(progress.best_miou);
        }
        drop(rx);
        Ok(summary)
    })
}
