//! `p2net info`'s inspection of a dataset, as a library: what each
//! sequence holds and what is inconsistent in it ([`inspect_sequence`]),
//! and how its scans compare with real KITTI ([`dataset_stats`]).

use rayon::prelude::*;
use serde::Serialize;

use crate::{
    Dataset, LabelConfig, ScanStats, Sequence, StatsSummary, list_frames, read_calib, read_labels,
    read_poses, read_times,
};

/// What [`inspect_sequence`] found in one sequence.
#[derive(Clone, Debug, Serialize)]
pub struct SequenceInfo {
    pub id: String,
    pub frames: usize,
    pub points_min: u64,
    pub points_median: u64,
    pub points_max: u64,
    pub points_total: u64,
    pub labels: bool,
    pub poses: bool,
    pub calib: bool,
    pub times: bool,
    /// Points per train id (ground truth), in train-id order.
    pub label_histogram: Vec<u64>,
    pub problems: Vec<String>,
    /// Ranges and remissions of up to `STATS_FRAMES` scans.
    #[serde(skip)]
    pub scan_stats: ScanStats,
}

/// Scans per sequence whose points are read for the range and remission
/// summary, evenly spaced: reading every scan of a full KITTI sequence
/// would take minutes, and 20 frames give the deciles to a few per cent.
const STATS_FRAMES: usize = 20;

fn evenly_spaced(frames: &[u32], k: usize) -> Vec<u32> {
    if frames.len() <= k {
        return frames.to_vec();
    }
    (0..k).map(|i| frames[i * frames.len() / k]).collect()
}

/// Points, ranges and remissions of up to `STATS_FRAMES` scans of `seq`
/// (a scan that cannot be read is left out: the size check reports it).
fn scan_stats(seq: &Sequence, config: &LabelConfig) -> ScanStats {
    let lut = config.raw_to_train();
    let q = config.num_classes();
    evenly_spaced(&seq.frames, STATS_FRAMES)
        .par_iter()
        .filter_map(|f| seq.read_scan(*f).ok())
        .map(|scan| {
            let mut s = ScanStats::new(q);
            s.add_frame(&scan, None, &lut);
            s
        })
        .reduce(
            || ScanStats::new(q),
            |mut a, b| {
                a.merge(&b);
                a
            },
        )
}

/// Everything `p2net info` checks in sequence `id` of `ds`: scan sizes and
/// numbering, labels (their counts against the scans, the raw-id rule),
/// poses, calibration and times against the scan count, and the range and
/// remission statistics of up to `STATS_FRAMES` scans. Problems are
/// collected (each naming its file), never raised: one report lists them
/// all.
pub fn inspect_sequence(ds: &Dataset, id: &str, config: &LabelConfig) -> SequenceInfo {
    let dir = ds.sequence_dir(id);
    let mut problems = Vec::new();
    let frames = match ds.sequence(id) {
        Ok(s) => s.frames,
        Err(e) => {
            problems.push(e.to_string());
            Vec::new()
        }
    };
    let seq = Sequence {
        id: id.to_string(),
        dir: dir.clone(),
        frames: frames.clone(),
        poses_at: ds.poses_at.clone(),
    };
    if let (Some(first), Some(last)) = (frames.first(), frames.last())
        && (*first != 0 || (*last - *first) as usize + 1 != frames.len())
    {
        problems.push(format!(
            "scan numbers are not 0..{}: {} scans from {first:06} to {last:06}",
            frames.len().saturating_sub(1),
            frames.len()
        ));
    }
    let mut sizes = Vec::with_capacity(frames.len());
    for f in &frames {
        let path = seq.scan_path(*f);
        match std::fs::metadata(&path) {
            Ok(m) if m.len() % 16 == 0 => sizes.push(m.len() / 16),
            Ok(m) => problems.push(format!(
                "{}: size {} is not a multiple of 16",
                path.display(),
                m.len()
            )),
            Err(e) => problems.push(format!("{}: {e}", path.display())),
        }
    }
    let labels = seq.has_labels();
    let q = config.num_classes();
    let mut label_histogram = vec![0u64; q];
    if labels {
        let label_frames = list_frames(&dir.join("labels"), "label").unwrap_or_default();
        if label_frames != frames {
            problems.push(format!(
                "labels/ has {} files for {} scans, or their numbers differ",
                label_frames.len(),
                frames.len()
            ));
        }
        let lut = config.raw_to_train();
        let per_frame: Vec<Result<Vec<u64>, String>> = frames
            .par_iter()
            .filter(|f| label_frames.binary_search(f).is_ok())
            .map(|f| {
                let expected = std::fs::metadata(seq.scan_path(*f))
                    .ok()
                    .map(|m| (m.len() / 16) as usize);
                let labels =
                    read_labels(&seq.label_path(*f), expected).map_err(|e| e.to_string())?;
                let mut h = vec![0u64; q];
                lut.count_train_ids(&labels, &seq.label_path(*f), &mut h)
                    .map_err(|e| e.to_string())?;
                Ok(h)
            })
            .collect();
        for r in per_frame {
            match r {
                Ok(h) => label_histogram.iter_mut().zip(h).for_each(|(a, b)| *a += b),
                Err(e) => problems.push(e),
            }
        }
    }
    let poses = seq.poses_path().is_file();
    if poses {
        match read_poses(&seq.poses_path()) {
            Ok(p) if p.len() < frames.len() => problems.push(format!(
                "{}: {} poses for {} scans",
                seq.poses_path().display(),
                p.len(),
                frames.len()
            )),
            Ok(_) => {}
            Err(e) => problems.push(e.to_string()),
        }
    }
    let calib = seq.calib_path().is_file();
    if calib && let Err(e) = read_calib(&seq.calib_path()) {
        problems.push(e.to_string());
    }
    // A calib.txt without poses is a dataset for `--poses odometry`.
    if poses && !calib {
        problems.push("poses.txt needs calib.txt beside it to align frames".into());
    }
    let times = seq.times_path().is_file();
    if times {
        match read_times(&seq.times_path()) {
            Ok(t) if t.len() < frames.len() => problems.push(format!(
                "{}: {} times for {} scans",
                seq.times_path().display(),
                t.len(),
                frames.len()
            )),
            Ok(_) => {}
            Err(e) => problems.push(e.to_string()),
        }
    }
    let mut sorted = sizes.clone();
    sorted.sort_unstable();
    let scan_stats = scan_stats(&seq, config);
    SequenceInfo {
        id: id.to_string(),
        frames: frames.len(),
        points_min: sorted.first().copied().unwrap_or(0),
        points_median: sorted.get(sorted.len() / 2).copied().unwrap_or(0),
        points_max: sorted.last().copied().unwrap_or(0),
        points_total: sizes.iter().sum(),
        labels,
        poses,
        calib,
        times,
        label_histogram,
        problems,
        scan_stats,
    }
}

/// Points per train id over all sequences.
pub fn label_totals(infos: &[SequenceInfo], q: usize) -> Vec<u64> {
    let mut total = vec![0u64; q];
    for i in infos {
        total
            .iter_mut()
            .zip(&i.label_histogram)
            .for_each(|(a, b)| *a += b);
    }
    total
}

/// The summary to put beside real KITTI's: ranges and remissions of the
/// sampled scans, class shares of all the ground truth.
pub fn dataset_stats(infos: &[SequenceInfo], config: &LabelConfig) -> StatsSummary {
    let mut stats = ScanStats::new(config.num_classes());
    for i in infos {
        stats.merge(&i.scan_stats);
    }
    stats.class_points = label_totals(infos, config.num_classes());
    stats.summary(config)
}
