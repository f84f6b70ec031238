//! Training a base segmenter: Adam, cross-entropy with train id 0 ignored,
//! one frame (of `points` random points) per step, learning rate
//! `lr * lr_decay^epoch`, validation mIoU (official metric, every point of
//! the validation frames) after each epoch, `metrics.csv`, `config.json`,
//! last / best safetensors, resume.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use burn::nn::loss::CrossEntropyLossConfig;
use burn::optim::{AdamConfig, ModuleOptimizer, OptimizerRecord};
use burn::tensor::{Bytes, Device, Int, Tensor, TensorData};
use p2net_kitti::{Dataset, LabelConfig, RawToTrain};
use p2net_metrics::ConfusionMatrix;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, SegError};
use crate::model::{
    self, ArchConfig, BEST_WEIGHTS, CONFIG_FILE, LAST_WEIGHTS, METRICS_FILE, METRICS_HEADER,
    Prepared, STATE_DIR, STATE_MODEL, STATE_OPTIM, STATE_PROGRESS, SegRunConfig, TrainSettings,
};
use crate::predict::{Segmenter, argmax_valid, frame_seed, mix, random_subset};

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

/// One finished epoch, as in `metrics.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochReport {
    pub epoch: usize,
    /// Mean training cross-entropy of the epoch's steps.
    pub loss: f64,
    pub lr: f64,
    /// Validation mIoU (official metric, 0..1); NaN without validation
    /// sequences.
    pub val_miou: f64,
    /// Wall time of the epoch, validation included.
    pub seconds: f64,
    /// Wall time of the validation alone.
    pub val_seconds: f64,
    pub best: bool,
}

/// Progress events for a progress bar.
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
        frames: usize,
    },
    Epoch(&'a EpochReport),
}

/// What a call of [`train`] did.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub start_epoch: usize,
    pub reports: Vec<EpochReport>,
    pub best_epoch: Option<usize>,
    pub best_miou: Option<f64>,
    pub train_frames: usize,
    pub val_frames: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Progress {
    epochs_done: usize,
    best_epoch: Option<usize>,
    best_miou: Option<f64>,
}

fn state_path(run_dir: &Path, name: &str) -> PathBuf {
    run_dir.join(STATE_DIR).join(name)
}

/// `(sequence, frame)` of every frame with labels.
fn labelled_frames(ds: &Dataset, seqs: &[String], stride: usize) -> Result<Vec<(String, u32)>> {
    let mut out = Vec::new();
    for s in seqs {
        let seq = ds.sequence(s)?;
        if !seq.has_labels() {
            return Err(SegError::Input(format!(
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
struct Sample {
    prepared: Prepared,
    labels: Vec<i64>,
}

fn load_sample(
    ds: &Dataset,
    lut: &RawToTrain,
    arch: &ArchConfig,
    seq: &str,
    frame: u32,
    points: usize,
    seed: u64,
) -> Result<Sample> {
    let s = ds.sequence(seq)?;
    let scan = s.read_scan(frame)?;
    let gt = s.read_labels(frame, scan.len())?;
    let keep = random_subset(scan.len(), points, seed);
    let xyz: Vec<[f32; 3]> = keep.iter().map(|&i| scan.xyz[i as usize]).collect();
    let rem: Vec<f32> = keep.iter().map(|&i| scan.remission[i as usize]).collect();
    let labels = keep
        .iter()
        .map(|&i| lut.get(gt[i as usize] & 0xFFFF).unwrap_or(0) as i64)
        .collect();
    Ok(Sample {
        prepared: arch.prepare(&xyz, &rem),
        labels,
    })
}

/// The frame order of an epoch (seeded shuffle; the same on resume).
fn epoch_order(seed: u64, epoch: usize, frames: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..frames).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(seed, epoch as u64)));
    order
}

fn read_metrics_rows(path: &Path, keep_below: usize) -> Result<Vec<String>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| SegError::io(path, e))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if i == 0 || line.trim().is_empty() {
            continue;
        }
        let epoch: usize = line
            .split(',')
            .next()
            .and_then(|f| f.trim().parse().ok())
            .ok_or_else(|| SegError::file(path, format!("line {}: bad row {line:?}", i + 1)))?;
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
        .map_err(|e| SegError::file(path, format!("cannot serialise optimizer: {e:?}")))?;
    p2net_kitti::atomic_write_bytes(path, &bytes)?;
    Ok(())
}

fn load_optim(optim: ModuleOptimizer, path: &Path) -> Result<ModuleOptimizer> {
    let bytes = std::fs::read(path).map_err(|e| SegError::io(path, e))?;
    let record = OptimizerRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| SegError::file(path, format!("bad optimizer state: {e:?}")))?;
    Ok(optim.load_record(record))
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
        let gt: Vec<u32> = gt
            .iter()
            .map(|&l| lut.get(l & 0xFFFF).unwrap_or(0))
            .collect();
        cm.add_all(&pred, &gt);
    }
    Ok(cm.report(&labels.learning_ignore).miou)
}

/// Trains a PointNet or PointNet++ into `opts.run_dir` on `device` (cpu
/// or cuda; the autodiff device is derived from it).
///
/// - `resume = false`: the directory must not hold a run (`config.json`).
/// - `resume = true`: its `config.json` must match in everything but the
///   number of epochs; training continues after the last finished epoch
///   with that epoch's model and Adam state.
///
/// After each epoch: validation mIoU on every `val_stride`-th frame of the
/// validation sequences (all points), then `last.safetensors`,
/// `best.safetensors` (best validation mIoU so far), `state/`,
/// `metrics.csv` and, last, `state/progress.json`, all written atomically.
pub fn train(
    opts: &TrainOptions,
    device: &Device,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<TrainSummary> {
    opts.arch.validate()?;
    let settings = &opts.settings;
    if settings.points == 0 || settings.epochs == 0 {
        return Err(SegError::Input(
            "--points and --epochs must be at least 1".into(),
        ));
    }
    let q = opts.labels.num_classes();
    if opts.arch.q() != q {
        return Err(SegError::Input(format!(
            "network for {} classes, label config has {q}",
            opts.arch.q()
        )));
    }
    let ds = Dataset::open(&opts.dataset)?;
    let train_frames = labelled_frames(&ds, &opts.train_sequences, 1)?;
    if train_frames.is_empty() {
        return Err(SegError::Input("no labelled training frames".into()));
    }
    let val_frames = labelled_frames(&ds, &opts.val_sequences, settings.val_stride)?;
    let config = SegRunConfig {
        p2net_version: crate::P2NET_VERSION.to_string(),
        net: opts.arch.clone(),
        train: settings.clone(),
        label_config_fingerprint: opts.labels.fingerprint(),
        train_sequences: opts.train_sequences.clone(),
        val_sequences: opts.val_sequences.clone(),
        dataset: opts.dataset.clone(),
    };
    let run_dir = &opts.run_dir;
    let config_path = run_dir.join(CONFIG_FILE);
    let progress_path = state_path(run_dir, STATE_PROGRESS);
    let metrics_path = run_dir.join(METRICS_FILE);

    let plain = device.clone().inner();
    let ad = plain.clone().autodiff();
    let mut net = opts.arch.init(&ad, mix(settings.seed, 0x1417));
    let mut optim = AdamConfig::new().init();
    let mut progress = Progress {
        epochs_done: 0,
        best_epoch: None,
        best_miou: None,
    };
    if opts.resume {
        let on_disk = model::load_run_config(run_dir)?;
        on_disk.check_resumable(&config_path, &config)?;
        if progress_path.is_file() {
            progress = model::read_json(&progress_path)?;
            let p = state_path(run_dir, STATE_MODEL);
            let bytes = std::fs::read(&p).map_err(|e| SegError::io(&p, e))?;
            net = net
                .load_state(bytes)
                .map_err(|e| SegError::file(&p, format!("model state does not fit: {e}")))?;
            optim = load_optim(optim, &state_path(run_dir, STATE_OPTIM))?;
        }
        model::write_json(&config_path, &config)?;
    } else {
        if config_path.exists() {
            return Err(SegError::file(
                &config_path,
                "a run already exists here; use --resume to continue it or pick another --out",
            ));
        }
        std::fs::create_dir_all(run_dir).map_err(|e| SegError::io(run_dir, e))?;
        model::write_json(&config_path, &config)?;
    }
    let mut rows = read_metrics_rows(&metrics_path, progress.epochs_done)?;
    let start_epoch = progress.epochs_done;
    let mut summary = TrainSummary {
        start_epoch,
        reports: Vec::new(),
        best_epoch: progress.best_epoch,
        best_miou: progress.best_miou,
        train_frames: train_frames.len(),
        val_frames: val_frames.len(),
    };
    if start_epoch >= settings.epochs {
        return Ok(summary);
    }
    let loss_fn = CrossEntropyLossConfig::new()
        .with_pad_tokens(Some(vec![0]))
        .init(&ad);
    let lut = opts.labels.raw_to_train();
    let frames = train_frames.len();

    std::thread::scope(|scope| -> Result<TrainSummary> {
        let (tx, rx) = mpsc::sync_channel::<Result<Sample>>(settings.prefetch.max(1));
        let (ds_ref, lut_ref, arch, tf) = (&ds, &lut, &opts.arch, &train_frames);
        let (seed, points, epochs) = (settings.seed, settings.points, settings.epochs);
        scope.spawn(move || {
            for epoch in start_epoch..epochs {
                for (step, &i) in epoch_order(seed, epoch, frames).iter().enumerate() {
                    let (s, f) = &tf[i];
                    let sseed = mix(mix(seed, epoch as u64 + 0x1000), step as u64);
                    let sample = load_sample(ds_ref, lut_ref, arch, s, *f, points, sseed);
                    if tx.send(sample).is_err() {
                        return;
                    }
                }
            }
        });

        for epoch in start_epoch..settings.epochs {
            let t0 = Instant::now();
            let lr = settings.lr_at(epoch);
            let (mut loss_sum, mut loss_n) = (0.0f64, 0usize);
            for step in 0..frames {
                let sample = rx
                    .recv()
                    .map_err(|_| SegError::Input("frame loader stopped".into()))??;
                if sample.prepared.n < 2 || sample.labels.iter().all(|&l| l == 0) {
                    continue;
                }
                let n = sample.labels.len();
                let y = Tensor::<1, Int>::from_data(TensorData::new(sample.labels, [n]), &ad);
                let logits = net.forward(&sample.prepared, &ad);
                let loss = loss_fn.forward(logits, y);
                let lv = loss.clone().into_scalar::<f32>() as f64;
                net = net.step(&mut optim, lr, loss.backward());
                loss_sum += lv;
                loss_n += 1;
                on_event(TrainEvent::Step {
                    epoch,
                    step,
                    steps: frames,
                    loss: lv,
                });
            }
            let loss = if loss_n > 0 {
                loss_sum / loss_n as f64
            } else {
                f64::NAN
            };
            on_event(TrainEvent::Validating {
                epoch,
                frames: val_frames.len(),
            });
            let tv = Instant::now();
            // `valid()` also syncs the BatchNorm running statistics, which
            // the weight files below read.
            let valid = net.valid();
            let val_miou = if val_frames.is_empty() {
                f64::NAN
            } else {
                let seg = Segmenter::from_net(config.clone(), valid, &plain);
                validate(&seg, &ds, &opts.labels, &val_frames)?
            };
            let val_seconds = tv.elapsed().as_secs_f64();
            let best = match progress.best_miou {
                None => true,
                Some(b) => val_miou.is_nan() || b.is_nan() || val_miou > b,
            };
            model::save_weights(&net, &run_dir.join(LAST_WEIGHTS))?;
            if best {
                model::save_weights(&net, &run_dir.join(BEST_WEIGHTS))?;
                progress.best_epoch = Some(epoch);
                progress.best_miou = Some(val_miou);
            }
            let sp = state_path(run_dir, STATE_MODEL);
            let bytes = net
                .state_bytes()
                .map_err(|e| SegError::file(&sp, format!("cannot serialise model state: {e}")))?;
            p2net_kitti::atomic_write_bytes(&sp, &bytes)?;
            save_optim(&optim, &state_path(run_dir, STATE_OPTIM))?;
            let seconds = t0.elapsed().as_secs_f64();
            rows.push(format!(
                "{epoch},{loss:.6},{lr:.6e},{val_miou:.6},{seconds:.3}"
            ));
            write_metrics(&metrics_path, &rows)?;
            progress.epochs_done = epoch + 1;
            model::write_json(&progress_path, &progress)?;
            let report = EpochReport {
                epoch,
                loss,
                lr,
                val_miou,
                seconds,
                val_seconds,
                best,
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

/// Loads the run for inference after training (best weights).
pub fn load_trained(run_dir: &Path, labels: &LabelConfig, device: &Device) -> Result<Segmenter> {
    Segmenter::load(run_dir, model::Which::Best, labels, device)
}
