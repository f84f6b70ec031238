//! Run directories written before the training engine (p2net 0.1.0 as of
//! the commit before it, checked in under `tests/data/runs-0.1.0`, made from
//! a tiny simulated dataset): they still load, and a P²Net run resumes on
//! the engine, its five-column `metrics.csv` rows padded to the new columns.

use std::path::{Path, PathBuf};

use p2net_kitti::{LabelConfig, Scan};
use p2net_models::segmenters::{ArchConfig, Segmenter};
use p2net_models::{
    Device, PointSampler, SourceError, TrainFrame, TrainSource, Which, load_model, load_run_config,
    train,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn old_run(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/runs-0.1.0")
        .join(name)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

struct Random {
    cols: usize,
    seed: u64,
}

impl TrainSource<TrainFrame> for Random {
    fn num_frames(&self) -> usize {
        3
    }
    fn load(&self, index: usize, sampler: &PointSampler) -> Result<TrainFrame, SourceError> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed + index as u64);
        let n = 300;
        Ok(sampler.apply(TrainFrame {
            n,
            cols: self.cols,
            features: (0..n * self.cols)
                .map(|_| rng.random_range(0.0..1.0))
                .collect(),
            labels: (0..n).map(|_| rng.random_range(0..20)).collect(),
            class_weights: None,
            head: Default::default(),
            soft: None,
        }))
    }
}

#[test]
fn old_p2net_run_loads_and_resumes_on_the_engine() {
    let labels = LabelConfig::semantic_kitti();
    let (config, net) =
        load_model(&old_run("p2net"), Which::Best, 20, &labels.fingerprint()).unwrap();
    assert_eq!(config.net.hidden, vec![8, 8]);
    // Settings the old config lacks take their defaults.
    assert_eq!(config.train.frames_per_step, 1);
    assert_eq!(config.train.val_stride, 1);
    let cols = config.net.input_dim();
    let x: Vec<f32> = (0..10 * cols).map(|i| (i % 7) as f32 / 7.0).collect();
    let probs = net.predict_proba(&x, 10, cols).unwrap();
    for row in probs.chunks(20) {
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-4, "{row:?}");
    }

    let dir = tempfile::tempdir().unwrap();
    copy_dir(&old_run("p2net"), dir.path());
    let mut more = load_run_config(dir.path()).unwrap();
    more.train.epochs = 2;
    let seed = 5;
    println!("seed {seed}");
    let summary = train(
        dir.path(),
        &more,
        true,
        &Device::flex(),
        &Random { cols, seed },
        &mut |_, _| Ok(0.5),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(summary.start_epoch, 1);
    assert_eq!(summary.reports.len(), 1);
    let csv = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "epoch,loss,lr,val_miou,seconds,points_per_s,matmul_fraction"
    );
    assert_eq!(lines.len(), 3, "{csv}");
    assert!(
        lines[1].starts_with("0,2.951910,") && lines[1].ends_with(",,"),
        "{csv}"
    );
    let fields: Vec<&str> = lines[2].split(',').collect();
    assert_eq!(fields.len(), 7, "{csv}");
    assert!(fields[5].parse::<f64>().unwrap() > 0.0, "{csv}");
    assert!(fields[6].parse::<f64>().unwrap() > 0.0, "{csv}");
}

#[test]
fn old_pointnet_run_loads_and_scores_a_scan() {
    let labels = LabelConfig::semantic_kitti();
    let seg = Segmenter::load(&old_run("pointnet"), Which::Best, &labels, &Device::flex()).unwrap();
    assert!(matches!(seg.run.net, ArchConfig::PointNet(_)));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let scan = Scan {
        xyz: (0..500)
            .map(|_| {
                [
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-2.0..2.0),
                ]
            })
            .collect(),
        remission: (0..500).map(|_| rng.random_range(0.0..1.0)).collect(),
    };
    let (scores, _) = seg.infer_frame(&scan, 3).unwrap();
    assert_eq!(scores.n, 500);
    assert_eq!(scores.q, 20);
    assert!(scores.data.iter().all(|v| v.is_finite() && *v >= 0.0));
}
