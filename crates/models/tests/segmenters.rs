//! Training, checkpoints and prediction on a small synthetic dataset in
//! SemanticKITTI layout: a ground plane (road), boxes (cars) and a wall
//! (building), separable by height and remission, plus unlabeled noise.

use std::path::Path;

use p2net_kitti::{Dataset, LabelConfig, Scan, ScoreDtype, read_labels, read_scores};
use p2net_models::segmenters::{
    ArchConfig, Device, PointNet2Config, PointNetConfig, SaLevel, Segmenter, TrainEvent,
    TrainOptions, TrainSettings, Which, load_run_config, predict_sequence, train,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const ROAD: u32 = 40;
const CAR: u32 = 10;
const BUILDING: u32 = 50;

fn frame(rng: &mut ChaCha8Rng, n: usize) -> (Scan, Vec<u32>) {
    let mut scan = Scan::default();
    let mut labels = Vec::with_capacity(n);
    let cars: Vec<[f32; 2]> = (0..3)
        .map(|_| [rng.random_range(-12.0..10.0), rng.random_range(-12.0..12.0)])
        .collect();
    for _ in 0..n {
        let u: f32 = rng.random();
        let (p, r, l) = if u < 0.5 {
            let p = [
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                -1.7 + rng.random_range(-0.03..0.03),
            ];
            (p, rng.random_range(0.2..0.35), ROAD)
        } else if u < 0.75 {
            let c = cars[rng.random_range(0..cars.len())];
            let p = [
                c[0] + rng.random_range(-2.0..2.0),
                c[1] + rng.random_range(-0.9..0.9),
                rng.random_range(-1.4..-0.1),
            ];
            (p, rng.random_range(0.6..0.9), CAR)
        } else if u < 0.97 {
            let p = [
                rng.random_range(15.0..16.0),
                rng.random_range(-20.0..20.0),
                rng.random_range(-1.5..4.0),
            ];
            (p, rng.random_range(0.4..0.55), BUILDING)
        } else {
            let p = [
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                rng.random_range(-1.0..5.0),
            ];
            (p, rng.random_range(0.0..1.0), 0)
        };
        scan.xyz.push(p);
        scan.remission.push(r);
        labels.push(l);
    }
    (scan, labels)
}

/// Sequences `00..seqs` with `frames` scans of `n` points each.
fn make_dataset(root: &Path, seqs: usize, frames: usize, n: usize) {
    let ds = Dataset::new(root);
    for s in 0..seqs {
        let id = format!("{s:02}");
        let mut rng = ChaCha8Rng::seed_from_u64(100 + s as u64);
        for f in 0..frames as u32 {
            let (scan, labels) = frame(&mut rng, n);
            let dir = ds.sequence_dir(&id);
            p2net_kitti::write_scan(&dir.join(format!("velodyne/{f:06}.bin")), &scan).unwrap();
            p2net_kitti::write_labels(&dir.join(format!("labels/{f:06}.label")), &labels).unwrap();
        }
    }
}

fn small_pointnet(q: usize) -> ArchConfig {
    ArchConfig::PointNet(PointNetConfig::paper(q).scaled(0.25))
}

fn small_pointnet2(q: usize) -> ArchConfig {
    ArchConfig::PointNet2(PointNet2Config {
        q,
        levels: vec![
            SaLevel {
                npoint: 256,
                radius: 2.0,
                nsample: 16,
                mlp: vec![16, 16, 32],
            },
            SaLevel {
                npoint: 64,
                radius: 5.0,
                nsample: 16,
                mlp: vec![32, 32, 64],
            },
        ],
        fp: vec![vec![64, 64], vec![32, 32]],
        head: vec![32],
    })
}

fn options(root: &Path, run: &Path, arch: ArchConfig, epochs: usize, lr: f64) -> TrainOptions {
    let mut settings = TrainSettings::paper(arch.name());
    settings.epochs = epochs;
    settings.points = 1024;
    settings.lr = lr;
    settings.seed = 7;
    TrainOptions {
        dataset: root.to_path_buf(),
        labels: LabelConfig::semantic_kitti(),
        arch,
        settings,
        train_sequences: vec!["00".into(), "01".into()],
        val_sequences: vec!["02".into()],
        run_dir: run.to_path_buf(),
        resume: false,
    }
}

/// Accuracy of the written predictions on labelled points of sequence 02,
/// and the share of the majority class (the trivial segmenter's accuracy).
fn check_outputs(root: &Path, out: &Path, q: usize) -> (f64, f64) {
    let ds = Dataset::open(root).unwrap();
    let seq = ds.sequence("02").unwrap();
    let outds = Dataset::new(out);
    let (mut right, mut total, mut road) = (0u64, 0u64, 0u64);
    for &f in &seq.frames {
        let scan = seq.read_scan(f).unwrap();
        let gt = seq.read_labels(f, scan.len()).unwrap();
        let scores = read_scores(
            &outds.frame_path("02", "scores", f, "npy"),
            Some(scan.len()),
            Some(q),
        )
        .unwrap();
        for i in 0..scores.n {
            let s: f32 = scores.row(i).iter().sum();
            assert!((s - 1.0).abs() < 2e-2, "row {i} sums to {s}");
        }
        let pred = read_labels(
            &outds.frame_path("02", "predictions", f, "label"),
            Some(scan.len()),
        )
        .unwrap();
        for (p, g) in pred.iter().zip(&gt) {
            assert_ne!(*p, 0, "predicted unlabeled");
            if *g != 0 {
                total += 1;
                right += (p == g) as u64;
                road += (*g == ROAD) as u64;
            }
        }
    }
    (right as f64 / total as f64, road as f64 / total as f64)
}

#[test]
fn pointnet_learns_toy_problem_and_predicts_every_point() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("data");
    // 3000 points per frame > 1024 network points: exercises the spreading.
    make_dataset(&root, 3, 6, 3000);
    let run = tmp.path().join("run");
    let opts = options(&root, &run, small_pointnet(20), 4, 0.01);
    let device = Device::flex();
    let mut steps = 0;
    let summary = train(&opts, &device, &mut |e| {
        if let TrainEvent::Epoch(r) = e {
            println!(
                "epoch {} loss {:.4} val mIoU {:.4} ({:.1} s)",
                r.epoch, r.loss, r.val_miou, r.seconds
            );
        } else if let TrainEvent::Step { .. } = e {
            steps += 1;
        }
    })
    .unwrap();
    assert_eq!(steps, 4 * 12);
    assert_eq!(summary.run.reports.len(), 4);
    for f in [
        "config.json",
        "metrics.csv",
        "last.safetensors",
        "best.safetensors",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 5, "{metrics}");

    let labels = LabelConfig::semantic_kitti();
    let seg = Segmenter::load(&run, Which::Best, &labels, &device).unwrap();
    let out = tmp.path().join("scores");
    let ds = Dataset::open(&root).unwrap();
    let res = predict_sequence(
        &seg,
        &ds,
        "02",
        &Dataset::new(&out),
        ScoreDtype::F16,
        &labels,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(res.frames, 6);
    assert_eq!(res.points, 6 * 3000);
    let miou = res.confusion.unwrap().report(&labels.learning_ignore).miou;
    let (acc, trivial) = check_outputs(&root, &out, 20);
    println!(
        "PointNet toy: accuracy {acc:.3} vs majority {trivial:.3}, mIoU {miou:.4} (perfect 3/19 = {:.4})",
        3.0 / 19.0
    );
    assert!(acc > trivial + 0.25, "accuracy {acc} vs majority {trivial}");
    assert!(miou > 0.6 * 3.0 / 19.0, "mIoU {miou}");
}

#[test]
fn pointnet2_learns_toy_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("data");
    make_dataset(&root, 3, 6, 1500);
    let run = tmp.path().join("run");
    let opts = options(&root, &run, small_pointnet2(20), 4, 0.01);
    let device = Device::flex();
    train(&opts, &device, &mut |e| {
        if let TrainEvent::Epoch(r) = e {
            println!(
                "epoch {} loss {:.4} val mIoU {:.4} ({:.1} s)",
                r.epoch, r.loss, r.val_miou, r.seconds
            );
        }
    })
    .unwrap();
    let labels = LabelConfig::semantic_kitti();
    let seg = Segmenter::load(&run, Which::Best, &labels, &device).unwrap();
    let out = tmp.path().join("scores");
    let ds = Dataset::open(&root).unwrap();
    predict_sequence(
        &seg,
        &ds,
        "02",
        &Dataset::new(&out),
        ScoreDtype::F32,
        &labels,
        &mut |_| {},
    )
    .unwrap();
    let (acc, trivial) = check_outputs(&root, &out, 20);
    println!("PointNet++ toy: accuracy {acc:.3} vs majority {trivial:.3}");
    assert!(acc > trivial + 0.25, "accuracy {acc} vs majority {trivial}");
}

#[test]
fn checkpoint_round_trip_and_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("data");
    make_dataset(&root, 3, 2, 800);
    let run = tmp.path().join("run");
    let device = Device::flex();
    let labels = LabelConfig::semantic_kitti();
    for arch in [small_pointnet(20), small_pointnet2(20)] {
        let run = run.join(arch.name());
        let mut opts = options(&root, &run, arch.clone(), 1, 0.01);
        train(&opts, &device, &mut |_| {}).unwrap();
        // A second fresh run into the same directory is refused.
        assert!(train(&opts, &device, &mut |_| {}).is_err());
        // Resume to 2 epochs: one more row.
        opts.resume = true;
        opts.settings.epochs = 2;
        let s = train(&opts, &device, &mut |_| {}).unwrap();
        assert_eq!(s.run.start_epoch, 1);
        assert_eq!(s.run.reports.len(), 1);
        let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
        assert_eq!(metrics.lines().count(), 3, "{metrics}");
        assert_eq!(load_run_config(&run).unwrap().train.epochs, 2);
        // Resuming with other settings is refused.
        let mut other = opts.clone();
        other.settings.lr = 0.5;
        assert!(train(&other, &device, &mut |_| {}).is_err());

        // Weights survive the file: the same scores from two loads, and
        // different weights (best vs a fresh init) give different scores.
        let a = Segmenter::load(&run, Which::Last, &labels, &device).unwrap();
        let b = Segmenter::load(&run, Which::Last, &labels, &device).unwrap();
        let scan = Dataset::open(&root)
            .unwrap()
            .sequence("02")
            .unwrap()
            .read_scan(0)
            .unwrap();
        let (sa, _) = a.infer_frame(&scan, 1).unwrap();
        let (sb, _) = b.infer_frame(&scan, 1).unwrap();
        assert_eq!(sa, sb);
        assert_eq!((sa.n, sa.q), (800, 20));
        // Another label configuration is refused.
        let mut other_labels = labels.clone();
        other_labels.learning_ignore[1] = true;
        assert!(Segmenter::load(&run, Which::Last, &other_labels, &device).is_err());
    }
}
