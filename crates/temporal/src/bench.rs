//! Per-stage timing of the pipeline over the frames of a sequence (the
//! paper's Table IV). `p2net bench` prints what [`bench_frames`] measures.
//!
//! Later stages (the P²Net network, writing predictions, ...) join through
//! [`Stage`]: each extra stage runs after the features of every frame, is
//! timed on its own, and appears in the report under its name, between
//! `features` and `total`.

use std::time::Instant;

use glam::DMat4;
use p2net_kitti::{Dataset, Scan, Scores, Sequence, SequencePoses};

use crate::io::load_frame;
use crate::stream::{CorrespondenceStream, StreamStep};
use crate::{FeatureLayout, Features};
use crate::{Result, TemporalError};

/// A stage that runs on each frame after its features.
pub trait Stage {
    fn name(&self) -> &str;
    fn run(
        &mut self,
        step: &StreamStep,
        features: &Features,
    ) -> std::result::Result<(), Box<dyn std::error::Error + Send + Sync>>;
}

/// One frame to time: its name (for errors), pose, scan and scores.
pub struct BenchFrame {
    pub label: String,
    pub world_from_velo: DMat4,
    pub scan: Scan,
    pub scores: Scores,
}

/// Times of one frame, in milliseconds, in the order of
/// [`BenchReport::stages`].
#[derive(Debug, Clone)]
pub struct FrameTiming {
    pub label: String,
    pub points: usize,
    pub ms: Vec<f64>,
    pub nn_build_ms: f64,
    pub nn_query_ms: f64,
    /// Of `nn`: a variant layout's further neighbours (after the build and
    /// queries, which overlap).
    pub nn_variants_ms: f64,
    /// CPU time of the process (all threads) during `load`, `align + nn`
    /// and `features`, ms; `None` where /proc is not available.
    pub cpu_ms: Option<[f64; 3]>,
}

#[derive(Debug, Clone)]
pub struct BenchReport {
    pub frames: usize,
    pub points_mean: f64,
    /// `load, align, nn, features, <extra stages>, total`.
    pub stages: Vec<String>,
    /// Median over frames of each stage (ms per frame).
    pub median_ms: Vec<f64>,
    /// Median of the two parts of `nn`: building the frame's tree, and the
    /// K queries.
    pub nn_build_ms: f64,
    pub nn_query_ms: f64,
    /// Median CPU time (all threads together) of `load`, `align + nn` and
    /// `features`, ms per frame. Unlike wall time it hardly changes when
    /// other work shares the machine: CPU / threads is what the wall time
    /// would be on idle cores with perfect parallelism.
    pub cpu_ms: Option<[f64; 3]>,
    pub per_frame: Vec<FrameTiming>,
}

impl BenchReport {
    pub fn stage_ms(&self, name: &str) -> Option<f64> {
        self.stages
            .iter()
            .position(|s| s == name)
            .map(|i| self.median_ms[i])
    }
}

/// The median (mean of the middle two for an even count; 0 for none).
pub fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

/// Runs the pipeline over `frames` (loaded lazily: the time to produce each
/// item is the `load` stage) with the correspondences and features of
/// `layout`, plus `extra` stages. `on_frame` is called after each frame
/// (progress).
pub fn bench_frames(
    frames: impl Iterator<Item = Result<BenchFrame>>,
    layout: FeatureLayout,
    extra: &mut [Box<dyn Stage>],
    mut on_frame: impl FnMut(&FrameTiming),
) -> Result<BenchReport> {
    let mut stream = CorrespondenceStream::with_layout(layout)?;
    let mut stages: Vec<String> = ["load", "align", "nn", "features"]
        .map(String::from)
        .to_vec();
    stages.extend(extra.iter().map(|s| s.name().to_string()));
    stages.push("total".into());
    let mut per_frame = Vec::new();
    let mut frames = frames;
    let mut features = Features::empty();
    loop {
        let c0 = process_cpu_ns();
        let t0 = Instant::now();
        let Some(frame) = frames.next() else { break };
        let frame = frame?;
        let load = t0.elapsed();
        let c1 = process_cpu_ns();
        let t1 = Instant::now();
        let points = frame.scan.len();
        let mut step = stream.push(
            frame.label.clone(),
            frame.world_from_velo,
            frame.scan,
            frame.scores,
        )?;
        let c2 = process_cpu_ns();
        let tf = Instant::now();
        step.features_into(&mut features);
        step.times.features = tf.elapsed();
        let c3 = process_cpu_ns();
        let cpu_ms = match (c0, c1, c2, c3) {
            (Some(a), Some(b), Some(c), Some(d)) => Some([
                b.saturating_sub(a) as f64 / 1e6,
                c.saturating_sub(b) as f64 / 1e6,
                d.saturating_sub(c) as f64 / 1e6,
            ]),
            _ => None,
        };
        let mut ms = vec![
            ms(load),
            ms(step.times.align),
            ms(step.times.nn),
            ms(step.times.features),
        ];
        for s in extra.iter_mut() {
            let ts = Instant::now();
            s.run(&step, &features).map_err(|e| TemporalError::Stage {
                stage: s.name().to_string(),
                what: frame.label.clone(),
                msg: e.to_string(),
            })?;
            ms.push(self::ms(ts.elapsed()));
        }
        ms.push(self::ms(load + t1.elapsed()));
        let timing = FrameTiming {
            label: frame.label,
            points,
            ms,
            nn_build_ms: self::ms(step.times.nn_build),
            nn_query_ms: self::ms(step.times.nn_query),
            nn_variants_ms: self::ms(step.times.nn_variants),
            cpu_ms,
        };
        on_frame(&timing);
        per_frame.push(timing);
    }
    let n = per_frame.len();
    let median_ms = (0..stages.len())
        .map(|s| median(&per_frame.iter().map(|f| f.ms[s]).collect::<Vec<_>>()))
        .collect();
    Ok(BenchReport {
        frames: n,
        points_mean: if n == 0 {
            0.0
        } else {
            per_frame.iter().map(|f| f.points as f64).sum::<f64>() / n as f64
        },
        stages,
        median_ms,
        nn_build_ms: median(&per_frame.iter().map(|f| f.nn_build_ms).collect::<Vec<_>>()),
        nn_query_ms: median(&per_frame.iter().map(|f| f.nn_query_ms).collect::<Vec<_>>()),
        cpu_ms: if n > 0 && per_frame.iter().all(|f| f.cpu_ms.is_some()) {
            let col = |k: usize| {
                median(
                    &per_frame
                        .iter()
                        .map(|f| f.cpu_ms.unwrap()[k])
                        .collect::<Vec<_>>(),
                )
            };
            Some([col(0), col(1), col(2)])
        } else {
            None
        },
        per_frame,
    })
}

/// What [`bench_sequence`] runs.
#[derive(Debug, Clone, Copy)]
pub struct BenchOptions {
    /// Classes per point (the label config's q).
    pub q: usize,
    /// Previous frames K and a variant's further neighbours.
    pub layout: FeatureLayout,
    /// Only the first this many frames (all when `None`).
    pub max_frames: Option<usize>,
}

/// [`bench_frames`] over the frames of a sequence, scores from `scores`
/// (checked) or uniform when `None`.
pub fn bench_sequence(
    seq: &Sequence,
    poses: &SequencePoses,
    scores: Option<&Dataset>,
    opts: BenchOptions,
    extra: &mut [Box<dyn Stage>],
    on_frame: impl FnMut(&FrameTiming),
) -> Result<BenchReport> {
    let take = opts.max_frames.unwrap_or(usize::MAX);
    let frames = seq.frames.iter().take(take).map(|&f| {
        let (scan, sc) = load_frame(seq, scores, f, opts.q)?;
        Ok(BenchFrame {
            label: seq.scan_path(f).display().to_string(),
            world_from_velo: poses.world_from_velo(f as usize),
            scan,
            scores: sc,
        })
    });
    bench_frames(frames, opts.layout, extra, on_frame)
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// CPU time used so far by all threads of this process, in ns (Linux:
/// the sum of `/proc/self/task/*/schedstat`); `None` elsewhere.
pub fn process_cpu_ns() -> Option<u64> {
    let mut total = 0u64;
    for entry in std::fs::read_dir("/proc/self/task").ok()? {
        let path = entry.ok()?.path().join("schedstat");
        // A thread may end between listing and reading: skip it.
        if let Ok(text) = std::fs::read_to_string(path)
            && let Some(ns) = text
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
        {
            total += ns;
        }
    }
    Some(total)
}

/// The machine a benchmark ran on.
#[derive(Debug, Clone)]
pub struct Machine {
    /// CPU model (`/proc/cpuinfo`), or "unknown".
    pub cpu: String,
    /// Logical CPUs available to this process.
    pub logical_cpus: usize,
    /// Threads in the rayon pool the pipeline ran on.
    pub threads: usize,
}

impl std::fmt::Display for Machine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}, {} logical CPUs, {} threads",
            self.cpu, self.logical_cpus, self.threads
        )
    }
}

pub fn machine() -> Machine {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    Machine {
        cpu,
        logical_cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        threads: rayon::current_num_threads(),
    }
}
