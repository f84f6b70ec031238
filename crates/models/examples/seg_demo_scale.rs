//! Demo-scale measurements on simulated data: train a small PointNet and
//! PointNet++ on three simulated sequences, score a held-out one against a
//! trivial (majority-class) segmenter, and time inference per frame at the
//! paper's sizes.
//!
//! `cargo run --release -p p2net-models --example seg_demo_scale -- DIR [FRAMES] [EPOCHS] [POINTS]`

use std::path::PathBuf;
use std::time::Instant;

use p2net_kitti::{Dataset, LabelConfig, ScoreDtype};
use p2net_metrics::ConfusionMatrix;
use p2net_models::segmenters::{
    ArchConfig, Device, Segmenter, TrainEvent, TrainOptions, TrainSettings, Which,
    predict_sequence, train,
};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let root = PathBuf::from(args.get(1).expect("DIR"));
    let frames: usize = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(20);
    let epochs: usize = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(3);
    let points: usize = args.get(4).map(|s| s.parse().unwrap()).unwrap_or(8192);
    let data = root.join("data");
    let seqs: Vec<String> = ["00", "01", "02", "03"].map(String::from).to_vec();
    if !data.join("sequences/03/velodyne").is_dir() {
        let cfg = p2net_sim::SimConfig {
            frames,
            ..Default::default()
        };
        let t = Instant::now();
        let s = p2net_sim::simulate_dataset(&data, &seqs, &cfg, |_| {}).unwrap();
        println!(
            "simulated {} frames, {:.0} points/frame, {:.1} s",
            s.frames,
            s.points as f64 / s.frames as f64,
            t.elapsed().as_secs_f64()
        );
    }
    let labels = LabelConfig::semantic_kitti();
    let q = labels.num_classes();
    let device = Device::flex();
    let ds = Dataset::open(&data).unwrap();
    let threads = rayon::current_num_threads();
    println!("rayon threads: {threads}");

    // Trivial segmenter: the most frequent training class everywhere.
    let lut = labels.raw_to_train();
    let mut counts = vec![0u64; q];
    for s in &seqs[..3] {
        let seq = ds.sequence(s).unwrap();
        for &f in &seq.frames {
            let n = seq.read_scan(f).unwrap().len();
            for l in seq.read_labels(f, n).unwrap() {
                counts[lut.get(l & 0xFFFF).unwrap_or(0) as usize] += 1;
            }
        }
    }
    let major = (1..q).max_by_key(|&c| counts[c]).unwrap();
    let held = ds.sequence("03").unwrap();
    let mut trivial = ConfusionMatrix::new(q);
    for &f in &held.frames {
        let n = held.read_scan(f).unwrap().len();
        let gt: Vec<u32> = held
            .read_labels(f, n)
            .unwrap()
            .iter()
            .map(|&l| lut.get(l & 0xFFFF).unwrap_or(0))
            .collect();
        trivial.add_all(&vec![major as u32; n], &gt);
    }
    let tr = trivial.report(&labels.learning_ignore);
    println!(
        "trivial (always {}): mIoU {:.2} %, acc {:.2} %",
        labels.class_name(major),
        100.0 * tr.miou,
        100.0 * tr.acc
    );

    let archs = [
        ArchConfig::pointnet_small(q),
        ArchConfig::pointnet2_small(q),
    ];
    let only = std::env::var("ARCH").ok();
    for arch in archs {
        if only.as_deref().is_some_and(|o| o != arch.name()) {
            continue;
        }
        let run = root.join(format!("run-{}", arch.name()));
        let _ = std::fs::remove_dir_all(&run);
        let mut settings = TrainSettings::paper(arch.name());
        settings.epochs = epochs;
        settings.points = points;
        settings.val_stride = 4;
        if let Ok(lr) = std::env::var("LR") {
            settings.lr = lr.parse().unwrap();
        }
        let opts = TrainOptions {
            dataset: data.clone(),
            labels: labels.clone(),
            arch: arch.clone(),
            settings,
            train_sequences: seqs[..3].to_vec(),
            val_sequences: vec!["03".into()],
            run_dir: run.clone(),
            resume: false,
        };
        let t = Instant::now();
        train(&opts, &device, &mut |e| {
            if let TrainEvent::Epoch(r) = e {
                println!(
                    "{} epoch {} loss {:.4} val mIoU {:.2} % {:.1} s (val {:.1} s)",
                    arch.name(),
                    r.epoch,
                    r.loss,
                    100.0 * r.val_miou,
                    r.seconds,
                    r.val_seconds
                );
            }
        })
        .unwrap();
        println!(
            "{} trained in {:.1} s",
            arch.name(),
            t.elapsed().as_secs_f64()
        );
        let seg = Segmenter::load(&run, Which::Best, &labels, &device).unwrap();
        let out = Dataset::new(root.join(format!("scores-{}", arch.name())));
        let r =
            predict_sequence(&seg, &ds, "03", &out, ScoreDtype::F16, &labels, &mut |_| {}).unwrap();
        let rep = r.confusion.unwrap().report(&labels.learning_ignore);
        println!(
            "{} held-out 03: mIoU {:.2} %, acc {:.2} % (trivial {:.2} % / {:.2} %); {:.1} ms/frame ({} points in the network; network {:.1} ms, prepare {:.1} ms, spread {:.1} ms)",
            arch.name(),
            100.0 * rep.miou,
            100.0 * rep.acc,
            100.0 * tr.miou,
            100.0 * tr.acc,
            1000.0 * r.timing.total() / r.frames as f64,
            seg.points,
            1000.0 * r.timing.network / r.frames as f64,
            1000.0 * r.timing.prepare / r.frames as f64,
            1000.0 * r.timing.spread / r.frames as f64,
        );
    }
}
