//! `p2net simulate`: synthetic LiDAR sequences with ground truth, in
//! SemanticKITTI layout.

use crate::args;
use std::path::PathBuf;

use anyhow::{Context, Result};
use p2net_kitti::{LabelConfig, parse_sequence_list};
use p2net_sim::{SimConfig, simulate_dataset};
use serde::Serialize;

use crate::common::progress;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root to write (DIR/sequences/XX/...)
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Sequences to simulate, e.g. 00,01 or 00-03
    #[arg(long, value_name = "LIST", default_value = "00,01")]
    sequences: String,
    /// Frames per sequence (10 Hz)
    #[arg(long, value_name = "N", default_value_t = 40, value_parser = args::int_in(1, p2net_sim::MAX_FRAMES))]
    frames: usize,
    /// Seed: same seed, same bytes; each sequence gets its own scene
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// Laser beams: 64 HDL-64E-like (+2.0 to -24.8 degrees), 32 HDL-32E-like
    /// (+10.67 to -30.67), 16 VLP-16-like (+15 to -15); others: HDL-64E field of view
    #[arg(long, default_value_t = 64, value_parser = args::int_in(1, p2net_sim::MAX_BEAMS))]
    beams: usize,
    /// Firings per beam and revolution
    #[arg(long, default_value_t = 2048, value_parser = args::int_in(p2net_sim::AZIMUTH_STEPS.0, p2net_sim::AZIMUTH_STEPS.1))]
    azimuth_steps: usize,
    /// No returns beyond this range, metres
    #[arg(long, value_name = "M", default_value_t = 120.0, value_parser = args::f32_in(p2net_sim::MAX_RANGE_M.0, p2net_sim::MAX_RANGE_M.1))]
    max_range: f32,
    /// Print JSON instead of text
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct SequenceReport {
    id: String,
    frames: usize,
    points_total: u64,
    points_per_frame_mean: f64,
    points_per_frame_min: usize,
    points_per_frame_max: usize,
    /// Points per train id (train-id order).
    train_histogram: Vec<u64>,
    moving_points: u64,
}

#[derive(Serialize)]
struct Report {
    out: PathBuf,
    seed: u64,
    beams: usize,
    azimuth_steps: usize,
    max_range: f32,
    sequences: Vec<SequenceReport>,
    frames: usize,
    points: u64,
    /// Train ids present in the ground truth (1..19).
    classes_present: Vec<usize>,
    seconds: f64,
    frames_per_second: f64,
    ray_casting_frames_per_second: f64,
}

pub fn run(args: Args) -> Result<()> {
    let sequences = parse_sequence_list(&args.sequences)?;
    let cfg = SimConfig {
        frames: args.frames,
        seed: args.seed,
        azimuth_steps: args.azimuth_steps,
        max_range: args.max_range,
        ..SimConfig::default().with_beams(args.beams)
    };
    cfg.validate()?;
    let total = (sequences.len() * cfg.frames) as u64;
    let bar = progress(total, "simulate");
    let summary = simulate_dataset(&args.out, &sequences, &cfg, |done| {
        bar.set_position(done as u64);
    })
    .with_context(|| format!("simulating into {}", args.out.display()))?;
    bar.finish_and_clear();

    let config = LabelConfig::semantic_kitti();
    let lut = config.raw_to_train();
    let q = config.num_classes();
    let mut present = vec![false; q];
    let reports: Vec<SequenceReport> = summary
        .sequences
        .iter()
        .map(|s| {
            let mut hist = vec![0u64; q];
            let mut moving = 0;
            for (&raw, &n) in &s.raw_counts {
                let t = lut.get(raw).unwrap_or(0) as usize;
                if t < q {
                    hist[t] += n;
                    present[t] |= n > 0;
                }
                if p2net_sim::classes::is_moving(raw) {
                    moving += n;
                }
            }
            SequenceReport {
                id: s.id.clone(),
                frames: s.frames,
                points_total: s.points,
                points_per_frame_mean: s.points as f64 / s.frames.max(1) as f64,
                points_per_frame_min: s.min_points,
                points_per_frame_max: s.max_points,
                train_histogram: hist,
                moving_points: moving,
            }
        })
        .collect();
    let classes_present: Vec<usize> = (1..q).filter(|&t| present[t]).collect();
    let report = Report {
        out: args.out.clone(),
        seed: args.seed,
        beams: cfg.beams,
        azimuth_steps: cfg.azimuth_steps,
        max_range: cfg.max_range,
        sequences: reports,
        frames: summary.frames,
        points: summary.points,
        classes_present,
        seconds: summary.seconds,
        frames_per_second: summary.frames_per_second(),
        ray_casting_frames_per_second: summary.scan_frames_per_second(),
    };

    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "wrote {} sequence(s) to {} (seed {}, {} x {} rays, max range {} m)",
        report.sequences.len(),
        args.out.display(),
        report.seed,
        report.beams,
        report.azimuth_steps,
        report.max_range
    );
    println!(
        "{:>8} {:>7} {:>12} {:>10} {:>10} {:>10} {:>10}",
        "sequence", "frames", "points", "mean/frame", "min", "max", "moving"
    );
    for s in &report.sequences {
        println!(
            "{:>8} {:>7} {:>12} {:>10.0} {:>10} {:>10} {:>10}",
            s.id,
            s.frames,
            s.points_total,
            s.points_per_frame_mean,
            s.points_per_frame_min,
            s.points_per_frame_max,
            s.moving_points
        );
    }
    let missing: Vec<String> = (1..q)
        .filter(|t| !report.classes_present.contains(t))
        .map(|t| config.class_name(t))
        .collect();
    println!(
        "classes: {} of {} present{}",
        report.classes_present.len(),
        q - 1,
        if missing.is_empty() {
            String::new()
        } else {
            format!(" (missing: {})", missing.join(", "))
        }
    );
    println!(
        "{} frames in {:.2} s: {:.1} frames/s end to end, {:.1} frames/s ray casting ({} threads)",
        report.frames,
        report.seconds,
        report.frames_per_second,
        report.ray_casting_frames_per_second,
        rayon::current_num_threads()
    );
    Ok(())
}
