//! `p2net info`: what a dataset holds, and what is inconsistent in it, and
//! how its scans compare with real KITTI frames (class shares, points per
//! frame, range and remission deciles beside `p2net_kitti::REAL_KITTI`).

use std::path::PathBuf;

use anyhow::Result;
use p2net_kitti::{
    Dataset, LabelConfig, REAL_KITTI, ScanStats, Sequence, StatsSummary, list_frames,
    parse_sequence_list, read_calib, read_labels, read_poses, read_times,
};
use rayon::prelude::*;
use serde::Serialize;

use crate::common::ConfigArg;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (DATASET/sequences/XX/...)
    #[arg(long, value_name = "DIR", required_unless_present = "cpu")]
    dataset: Option<PathBuf>,
    /// Print the CPU tier the kernels run (scalar, avx2, avx512, amx;
    /// `P2NET_CPU` to pick a lower one) and the CPU's features
    #[arg(long)]
    cpu: bool,
    /// Only these sequences, e.g. 00-03,08 [default: all]
    #[arg(long, value_name = "LIST")]
    sequences: Option<String>,
    #[command(flatten)]
    config: ConfigArg,
    /// Print JSON instead of text
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct SequenceInfo {
    id: String,
    frames: usize,
    points_min: u64,
    points_median: u64,
    points_max: u64,
    points_total: u64,
    labels: bool,
    poses: bool,
    calib: bool,
    times: bool,
    /// Points per train id (ground truth), in train-id order.
    label_histogram: Vec<u64>,
    problems: Vec<String>,
    /// Ranges and remissions of up to `STATS_FRAMES` scans.
    #[serde(skip)]
    scan_stats: ScanStats,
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

fn inspect(ds: &Dataset, id: &str, config: &LabelConfig) -> SequenceInfo {
    let dir = ds.sequence_dir(id);
    let mut problems = Vec::new();
    let frames = match ds.sequence(id) {
        Ok(s) => s.frames,
        Err(e) => {
            problems.push(e.to_string());
            Vec::new()
        }
    };
    let seq = p2net_kitti::Sequence {
        id: id.to_string(),
        dir: dir.clone(),
        frames: frames.clone(),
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
                let train = lut
                    .train_ids(&labels, &seq.label_path(*f))
                    .map_err(|e| e.to_string())?;
                for t in train {
                    h[t as usize] += 1;
                }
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
    if poses != calib {
        problems.push("poses.txt and calib.txt must come together to align frames".into());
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
fn label_totals(infos: &[SequenceInfo], q: usize) -> Vec<u64> {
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
fn dataset_stats(infos: &[SequenceInfo], config: &LabelConfig) -> StatsSummary {
    let mut stats = ScanStats::new(config.num_classes());
    for i in infos {
        stats.merge(&i.scan_stats);
    }
    stats.class_points = label_totals(infos, config.num_classes());
    stats.summary(config)
}

pub fn run(args: Args) -> Result<()> {
    if args.cpu {
        let tiers: Vec<&str> = p2net_cpu::CpuTier::available()
            .iter()
            .map(|t| t.name())
            .collect();
        println!("{}", p2net_cpu::describe());
        println!("tiers this CPU runs: {}", tiers.join(", "));
        p2net_cpu::selected()?;
    }
    let Some(dataset) = &args.dataset else {
        return Ok(());
    };
    let config = args.config.load()?;
    let ds = Dataset::open(dataset)?;
    let ids = match &args.sequences {
        Some(spec) => parse_sequence_list(spec)?,
        None => ds.sequence_ids()?,
    };
    if ids.is_empty() {
        anyhow::bail!("{}: no sequences", ds.sequences_dir().display());
    }
    let infos: Vec<SequenceInfo> = ids.iter().map(|id| inspect(&ds, id, &config)).collect();
    let problems: usize = infos.iter().map(|i| i.problems.len()).sum();
    let stats = dataset_stats(&infos, &config);
    if args.json {
        let names: Vec<String> = (0..config.num_classes())
            .map(|c| config.class_name(c))
            .collect();
        let out = serde_json::json!({
            "dataset": ds.root,
            "classes": names,
            "sequences": infos,
            "problems": problems,
            "scan_statistics": stats,
            "real_kitti": REAL_KITTI,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print_text(&ds, &infos, &config);
        print_beside_real_kitti(&stats);
    }
    if problems > 0 {
        anyhow::bail!("{problems} problem(s) found in {}", ds.root.display());
    }
    Ok(())
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "no" }
}

fn print_text(ds: &Dataset, infos: &[SequenceInfo], config: &LabelConfig) {
    println!("dataset {}", ds.root.display());
    println!("| seq | frames | points min | median | max | labels | poses | calib | times |");
    println!("|-----|-------:|-----------:|-------:|----:|:------:|:-----:|:-----:|:-----:|");
    for i in infos {
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            i.id,
            i.frames,
            i.points_min,
            i.points_median,
            i.points_max,
            yes(i.labels),
            yes(i.poses),
            yes(i.calib),
            yes(i.times)
        );
    }
    let total = label_totals(infos, config.num_classes());
    let all: u64 = total.iter().sum();
    if all > 0 {
        println!(
            "\nground truth by class (all sequences; real KITTI: {}):",
            REAL_KITTI.class_source
        );
        for (c, n) in total.iter().enumerate() {
            let tag = if config.is_ignored(c) {
                " (ignored)"
            } else {
                ""
            };
            let name = config.class_name(c);
            println!(
                "  {:>2} {:<15} {:>10} {:6.2} %   real KITTI {:5.2} %{tag}",
                c,
                name,
                n,
                100.0 * *n as f64 / all as f64,
                REAL_KITTI.class_percent(&name)
            );
        }
    }
    for i in infos {
        for p in &i.problems {
            println!("problem in sequence {}: {p}", i.id);
        }
    }
}

fn deciles(v: &[f64; 9], digits: usize) -> String {
    v.iter()
        .map(|x| format!("{x:.digits$}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Points per frame, ranges and remissions beside real KITTI's.
fn print_beside_real_kitti(s: &StatsSummary) {
    if s.frames == 0 {
        return;
    }
    let r = &REAL_KITTI;
    println!(
        "\nscans beside real KITTI ({} scans read; real: {}):",
        s.frames, r.source
    );
    println!("| | this dataset | real KITTI |");
    println!("|---|---|---|");
    println!(
        "| points per frame | {:.0} | {:.0} |",
        s.points_per_frame, r.points_per_frame
    );
    println!(
        "| range deciles, m | {} | {} |",
        deciles(&s.range_deciles_m, 1),
        deciles(&r.range_deciles_m, 1)
    );
    println!(
        "| points within 5 m | {:.1} % | {:.1} % |",
        s.within_5m_percent, r.within_5m_percent
    );
    println!(
        "| remission deciles | {} | {} |",
        deciles(&s.remission_deciles, 2),
        deciles(&r.remission_deciles, 2)
    );
    println!(
        "| remission 0 | {:.1} % | {:.1} % |",
        s.zero_remission_percent, r.zero_remission_percent
    );
}
