//! The training loop: Adam, cross-entropy ignoring train id 0, one frame per
//! step, per-epoch learning-rate decay, validation after each epoch,
//! checkpoints and resume.

use std::path::Path;
use std::sync::mpsc;
use std::time::Instant;

use burn::nn::loss::CrossEntropyLossConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer, OptimizerRecord};
use burn::tensor::{Bytes, Device, Int, Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{ModelError, Result};
use crate::infer::FoldedNet;
use crate::net::P2Net;
use crate::run::{
    self, CONFIG_FILE, LAST_WEIGHTS, METRICS_FILE, METRICS_HEADER, Progress, RunConfig,
    STATE_MODEL, STATE_OPTIM, STATE_PROGRESS, state_path,
};

/// Errors of the caller's frame source and validation.
pub type SourceError = Box<dyn std::error::Error + Send + Sync>;

/// One training frame: a row-major `n x cols` feature matrix and the
/// ground-truth train id of every row (0 = ignored).
#[derive(Clone, Debug, Default)]
pub struct TrainFrame {
    pub n: usize,
    pub cols: usize,
    pub features: Vec<f32>,
    pub labels: Vec<u32>,
}

impl TrainFrame {
    /// The rows `keep` of this frame.
    pub fn select(&self, keep: &[usize]) -> TrainFrame {
        let mut features = Vec::with_capacity(keep.len() * self.cols);
        for &i in keep {
            features.extend_from_slice(&self.features[i * self.cols..(i + 1) * self.cols]);
        }
        TrainFrame {
            n: keep.len(),
            cols: self.cols,
            features,
            labels: keep.iter().map(|&i| self.labels[i]).collect(),
        }
    }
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
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut idx: Vec<usize> = (0..n).collect();
        for i in 0..self.points {
            let j = rng.random_range(i..n);
            idx.swap(i, j);
        }
        idx.truncate(self.points);
        idx.sort_unstable();
        Some(idx)
    }

    /// `frame` reduced to the picked points.
    pub fn apply(&self, frame: TrainFrame) -> TrainFrame {
        match self.pick(frame.n) {
            None => frame,
            Some(keep) => frame.select(&keep),
        }
    }
}

/// Where training frames come from. `load` is called on a producer thread,
/// ahead of the network (a bounded pipeline of `prefetch` frames), so
/// feature building overlaps with the network step. A source should return
/// `sampler.apply(frame)` (or build features only for `sampler.pick(n)`).
pub trait FrameSource: Sync {
    fn num_frames(&self) -> usize;
    fn load(&self, index: usize, sampler: &PointSampler) -> Result<TrainFrame, SourceError>;
}

/// One finished epoch, as in `metrics.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochReport {
    pub epoch: usize,
    /// Mean training cross-entropy over the epoch's steps.
    pub loss: f64,
    pub lr: f64,
    pub val_miou: f64,
    /// Wall time of the epoch, validation included.
    pub seconds: f64,
    /// Whether this epoch became `best.safetensors`.
    pub best: bool,
    /// Steps skipped because a frame had no labelled point.
    pub skipped: usize,
}

/// Progress events for a caller's progress bar.
#[derive(Debug)]
pub enum TrainEvent<'a> {
    Step {
        epoch: usize,
        step: usize,
        steps: usize,
        loss: f64,
    },
    Validating {
        epoch: usize,
    },
    Epoch(&'a EpochReport),
}

/// What a call of [`train`] did.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// The epoch this call started at (0, or where a resumed run stood).
    pub start_epoch: usize,
    pub reports: Vec<EpochReport>,
    pub best_epoch: Option<usize>,
    pub best_miou: Option<f64>,
}

fn mix(a: u64, b: u64) -> u64 {
    // splitmix64 of a combination; distinct streams per (seed, epoch, step).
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
    let mut rng = ChaCha8Rng::seed_from_u64(mix(seed, epoch as u64));
    order.shuffle(&mut rng);
    order
}

fn sampler_for(seed: u64, epoch: usize, step: usize, points: usize) -> PointSampler {
    PointSampler {
        points,
        seed: mix(mix(seed, epoch as u64 + 0x1000), step as u64),
    }
}

fn read_metrics_rows(path: &Path, keep_below: usize) -> Result<Vec<String>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| ModelError::io(path, e))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if i == 0 || line.trim().is_empty() {
            continue;
        }
        let epoch: usize = line
            .split(',')
            .next()
            .and_then(|f| f.trim().parse().ok())
            .ok_or_else(|| ModelError::file(path, format!("line {}: bad row {line:?}", i + 1)))?;
        if epoch < keep_below {
            rows.push(line.to_string());
        }
    }
    Ok(rows)
}

fn write_metrics(path: &Path, rows: &[String]) -> Result<()> {
    let mut text = String::from(METRICS_HEADER);
    text.push('\n');
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    p2net_kitti::atomic_write_bytes(path, text.as_bytes())?;
    Ok(())
}

fn save_optim(optim: &ModuleOptimizer, path: &Path) -> Result<()> {
    let bytes = optim
        .to_record()
        .into_bytes()
        .map_err(|e| ModelError::file(path, format!("cannot serialise optimizer: {e:?}")))?;
    p2net_kitti::atomic_write_bytes(path, &bytes)?;
    Ok(())
}

fn load_optim(optim: ModuleOptimizer, path: &Path) -> Result<ModuleOptimizer> {
    let bytes = std::fs::read(path).map_err(|e| ModelError::io(path, e))?;
    let record = OptimizerRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| ModelError::file(path, format!("bad optimizer state: {e:?}")))?;
    Ok(optim.load_record(record))
}

fn is_better(miou: f64, best: Option<f64>) -> bool {
    match best {
        None => true,
        Some(b) => miou > b || (!b.is_finite() && !miou.is_finite()),
    }
}

/// Trains P²Net into `run_dir`.
///
/// - `resume = false`: `run_dir` must not hold a run yet (`config.json`);
///   writes `config.json` first.
/// - `resume = true`: `run_dir/config.json` must match `config` in
///   everything but the number of epochs (q, label-config fingerprint,
///   network, settings, sequences; a mismatch is refused naming the file);
///   training continues after the last finished epoch, with the model and
///   Adam state of that epoch (`state/`), so the result is the same as an
///   uninterrupted run wherever the backend is deterministic.
///
/// Each epoch: the frames of `source` in a seeded shuffled order, one Adam
/// step per frame with `points` sampled points, learning rate
/// `lr * lr_decay^epoch`; then `validate(epoch, &folded_net)` gives the
/// validation mIoU (the caller runs the official metric), and
/// `last.safetensors`, `best.safetensors` (best validation mIoU so far),
/// `state/`, `metrics.csv` are written atomically, `state/progress.json`
/// last. An interrupted run loses at most the epoch it was in.
pub fn train(
    run_dir: &Path,
    config: &RunConfig,
    resume: bool,
    device: &Device,
    source: &dyn FrameSource,
    validate: &mut dyn FnMut(usize, &FoldedNet) -> Result<f64, SourceError>,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<TrainSummary> {
    config.net.validate()?;
    let settings = &config.train;
    if settings.points == 0 || settings.epochs == 0 {
        return Err(ModelError::Input(
            "--points and --epochs must be at least 1".into(),
        ));
    }
    let frames = source.num_frames();
    if frames == 0 {
        return Err(ModelError::Input("no training frames".into()));
    }
    let config_path = run_dir.join(CONFIG_FILE);
    let progress_path = state_path(run_dir, STATE_PROGRESS);
    let metrics_path = run_dir.join(METRICS_FILE);

    let ad_device = device.clone().inner().autodiff();
    let plain = device.clone().inner();
    let mut model = P2Net::new(&config.net, &ad_device, settings.seed)?;
    let mut optim = AdamConfig::new().init();
    let mut progress = Progress {
        epochs_done: 0,
        best_epoch: None,
        best_miou: None,
    };

    if resume {
        let on_disk = run::load_run_config(run_dir)?;
        on_disk.check_resumable(&config_path, config)?;
        if progress_path.is_file() {
            progress = run::read_json(&progress_path)?;
            model = run::load_model_state(model, &state_path(run_dir, STATE_MODEL))?;
            optim = load_optim(optim, &state_path(run_dir, STATE_OPTIM))?;
        }
        // The stored config takes the new number of epochs.
        run::write_json(&config_path, config)?;
    } else {
        if config_path.exists() {
            return Err(ModelError::file(
                &config_path,
                "a run already exists here; use --resume to continue it or pick another --out",
            ));
        }
        std::fs::create_dir_all(run_dir).map_err(|e| ModelError::io(run_dir, e))?;
        run::write_json(&config_path, config)?;
    }
    let mut rows = read_metrics_rows(&metrics_path, progress.epochs_done)?;
    let start_epoch = progress.epochs_done;
    let mut summary = TrainSummary {
        start_epoch,
        reports: Vec::new(),
        best_epoch: progress.best_epoch,
        best_miou: progress.best_miou,
    };
    if start_epoch >= settings.epochs {
        return Ok(summary);
    }

    let loss_fn = CrossEntropyLossConfig::new()
        .with_pad_tokens(Some(vec![0]))
        .init(&ad_device);
    let q = config.net.q;
    let cols = config.net.input_dim();

    std::thread::scope(|scope| -> Result<TrainSummary> {
        let (tx, rx) = mpsc::sync_channel::<(usize, usize, Result<TrainFrame, SourceError>)>(
            settings.prefetch.max(1),
        );
        let seed = settings.seed;
        let points = settings.points;
        let epochs = settings.epochs;
        scope.spawn(move || {
            for epoch in start_epoch..epochs {
                for (step, &index) in epoch_order(seed, epoch, frames).iter().enumerate() {
                    let sampler = sampler_for(seed, epoch, step, points);
                    let frame = source.load(index, &sampler);
                    if tx.send((epoch, index, frame)).is_err() {
                        return;
                    }
                }
            }
        });

        for epoch in start_epoch..settings.epochs {
            let t0 = Instant::now();
            let lr = settings.lr_at(epoch);
            let (mut loss_sum, mut loss_n, mut skipped) = (0.0f64, 0usize, 0usize);
            for step in 0..frames {
                let (e, index, frame) = rx
                    .recv()
                    .map_err(|_| ModelError::Input("frame producer stopped".into()))?;
                debug_assert_eq!(e, epoch);
                let frame = frame.map_err(|source| ModelError::Source { index, source })?;
                check_frame(&frame, cols, q, index)?;
                let frame = if frame.n > points {
                    // A source that ignored the sampler.
                    sampler_for(seed, epoch, step, points).apply(frame)
                } else {
                    frame
                };
                if frame.n < 2 || frame.labels.iter().all(|&l| l == 0) {
                    skipped += 1;
                    continue;
                }
                let n = frame.n;
                let x =
                    Tensor::<2>::from_data(TensorData::new(frame.features, [n, cols]), &ad_device);
                let y = Tensor::<1, Int>::from_data(
                    TensorData::new(
                        frame.labels.iter().map(|&l| l as i64).collect::<Vec<_>>(),
                        [n],
                    ),
                    &ad_device,
                );
                let logits = model.forward(x);
                let loss = loss_fn.forward(logits, y);
                let loss_value: f64 = loss.clone().into_scalar::<f32>() as f64;
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                model = optim.step(lr, model, grads);
                loss_sum += loss_value;
                loss_n += 1;
                on_event(TrainEvent::Step {
                    epoch,
                    step,
                    steps: frames,
                    loss: loss_value,
                });
            }
            let loss = if loss_n > 0 {
                loss_sum / loss_n as f64
            } else {
                f64::NAN
            };
            on_event(TrainEvent::Validating { epoch });
            let folded = model.fold(&plain);
            let val_miou = validate(epoch, &folded)
                .map_err(|source| ModelError::Validation { epoch, source })?;
            let best = is_better(val_miou, progress.best_miou);

            run::save_safetensors(&model, &run_dir.join(LAST_WEIGHTS))?;
            if best {
                run::save_safetensors(&model, &run_dir.join(crate::run::BEST_WEIGHTS))?;
                progress.best_epoch = Some(epoch);
                progress.best_miou = Some(val_miou);
            }
            run::save_model_state(&model, &state_path(run_dir, STATE_MODEL))?;
            save_optim(&optim, &state_path(run_dir, STATE_OPTIM))?;
            let seconds = t0.elapsed().as_secs_f64();
            rows.push(format!(
                "{epoch},{loss:.6},{lr:.6e},{val_miou:.6},{seconds:.3}"
            ));
            write_metrics(&metrics_path, &rows)?;
            progress.epochs_done = epoch + 1;
            run::write_json(&progress_path, &progress)?;

            let report = EpochReport {
                epoch,
                loss,
                lr,
                val_miou,
                seconds,
                best,
                skipped,
            };
            on_event(TrainEvent::Epoch(&report));
            summary.reports.push(report);
            summary.best_epoch = progress.best_epoch;
            summary.best_miou = progress.best_miou;
        }
        drop(rx);
        Ok(summary)
    })
}

fn check_frame(frame: &TrainFrame, cols: usize, q: usize, index: usize) -> Result<()> {
    let bad = |msg: String| ModelError::Source {
        index,
        source: msg.into(),
    };
    if frame.cols != cols {
        return Err(bad(format!(
            "{} feature columns, the network takes {cols}",
            frame.cols
        )));
    }
    if frame.features.len() != frame.n * cols || frame.labels.len() != frame.n {
        return Err(bad(format!(
            "{} floats and {} labels for {} points of {cols} columns",
            frame.features.len(),
            frame.labels.len(),
            frame.n
        )));
    }
    if let Some(&l) = frame.labels.iter().find(|&&l| l as usize >= q) {
        return Err(bad(format!("train id {l} outside 0..{q}")));
    }
    Ok(())
}
