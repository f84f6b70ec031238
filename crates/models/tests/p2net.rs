//! P²Net network, folding, training, checkpoints and resume.

use std::cell::RefCell;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use p2net_models::{
    FoldedNet, Head, ModelError, NetConfig, P2Net, PointSampler, RunConfig, ScoreAugment,
    SourceError, TrainFrame, TrainSettings, TrainSource, Which, load_model, train,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn paper_shape() {
    let c = NetConfig::paper(20, 2);
    assert_eq!(c.input_dim(), 71);
    assert_eq!(c.widths(), vec![71, 128, 1024, 512, 256, 128, 20]);
    assert_eq!(c.macs_per_point(), 830_848);
    // Linear weights and biases plus BatchNorm gamma and beta, by hand.
    let linear = (71 * 128 + 128)
        + (128 * 1024 + 1024)
        + (1024 * 512 + 512)
        + (512 * 256 + 256)
        + (256 * 128 + 128)
        + (128 * 20 + 20);
    assert_eq!(c.parameters(), linear + 2 * (128 + 1024 + 512 + 256 + 128));
    assert_eq!(c.parameters(), 837_012);
}

#[test]
fn variant_shapes() {
    // K = 2 previous frames, 3 neighbours in each, 8 spatial: 14 blocks of
    // q + 5 = 25 columns, then r_t and the own 20 scores.
    let c = NetConfig {
        neighbours: 3,
        spatial: 8,
        head: Head::Direct,
        ..NetConfig::paper(20, 2)
    };
    assert_eq!(c.input_dim(), 14 * 25 + 21);
    assert_eq!(c.widths()[0], 371);
    let k5 = NetConfig::paper(20, 5);
    assert_eq!(k5.input_dim(), 5 * 25 + 21);
    for bad in [
        NetConfig {
            neighbours: 0,
            ..NetConfig::paper(20, 2)
        },
        NetConfig {
            spatial: 33,
            head: Head::Direct,
            ..NetConfig::paper(20, 2)
        },
        NetConfig::paper(20, 0),
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(
            e.contains("neighbours") || e.contains("previous frames"),
            "{bad:?}: {e}"
        );
    }
}

/// A paper config.json has no variant fields (the file is what it was
/// before they existed) and reads back as the paper's feature; a variant
/// round-trips with its fields.
#[test]
fn variant_fields_in_config_json() {
    let paper = serde_json::to_value(NetConfig::paper(20, 2)).unwrap();
    assert_eq!(
        paper,
        serde_json::json!({"q": 20, "k": 2, "hidden": [128, 1024, 512, 256, 128]})
    );
    let old: NetConfig = serde_json::from_str(r#"{"q": 20, "k": 3, "hidden": [8]}"#).unwrap();
    assert_eq!((old.neighbours, old.spatial), (1, 0));
    assert!(old.layout().is_paper());
    let v = NetConfig {
        neighbours: 4,
        spatial: 2,
        head: Head::Direct,
        ..NetConfig::paper(20, 5)
    };
    let text = serde_json::to_string(&v).unwrap();
    assert!(
        text.contains(r#""neighbours":4"#) && text.contains(r#""spatial":2"#),
        "{text}"
    );
    assert_eq!(serde_json::from_str::<NetConfig>(&text).unwrap(), v);
}

fn random_features(n: usize, cols: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n * cols)
        .map(|_| rng.random_range(-2.0f32..2.0))
        .collect()
}

fn to_host(t: Tensor<2>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

/// BatchNorm folded into the Linear layers gives the same outputs as the
/// unfolded eval network (running statistics made non-trivial first).
#[test]
fn folded_matches_unfolded() {
    let config = NetConfig::paper(20, 2);
    let ad = Device::flex().autodiff();
    let net = P2Net::new(&config, &ad, 7).unwrap();
    // Training-mode forwards on shifted, scaled data move the running stats.
    for i in 0..5 {
        let x = Tensor::<2>::random([256, 71], Distribution::Normal(i as f64, 3.0), &ad);
        let _ = net.forward(x);
    }
    let plain = Device::flex();
    let eval = net.valid();
    let n = 700;
    let feats = random_features(n, 71, 1);
    let x = Tensor::<2>::from_data(
        burn::tensor::TensorData::new(feats.clone(), [n, 71]),
        &plain,
    );
    let unfolded_logits = to_host(eval.forward(x.clone()));
    let unfolded_probs = to_host(burn::tensor::activation::softmax(eval.forward(x), 1));
    let folded = net.fold(&config);
    let logits = folded.predict_logits(&feats, n, 71).unwrap();
    let probs = folded.predict_proba(&feats, n, 71).unwrap();
    let scale = unfolded_logits.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    let dl = max_abs_diff(&logits, &unfolded_logits);
    let dp = max_abs_diff(&probs, &unfolded_probs);
    println!(
        "folded vs unfolded: max |logit diff| {dl:e} (logit scale {scale}), max |prob diff| {dp:e}"
    );
    assert!(dp <= 1e-5, "probabilities differ by {dp}");
    assert!(dl <= 1e-5 * scale, "logits differ by {dl}");
    // And the f64 host reference of the folded form.
    let reference = folded.predict_logits_reference(&feats[..50 * 71], 50);
    let dr = max_abs_diff(&logits[..50 * 20], &reference);
    assert!(dr <= 1e-5 * scale, "reference differs by {dr}");
    for row in probs.chunks(20) {
        let s: f32 = row.iter().sum();
        assert!((s - 1.0).abs() < 1e-5);
    }
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn wrong_feature_width_is_refused() {
    let config = NetConfig {
        q: 4,
        k: 1,
        hidden: vec![8],
        neighbours: 1,
        spatial: 0,
        head: Head::Direct,
    };
    let net = P2Net::new(&config, &Device::flex(), 0)
        .unwrap()
        .fold(&config);
    let err = net.predict_proba(&[0.0; 20], 2, 10).unwrap_err();
    assert!(err.to_string().contains("columns"), "{err}");
}

#[test]
fn sampler_is_reproducible_and_distinct() {
    let s = PointSampler {
        points: 100,
        seed: 3,
    };
    assert_eq!(s.pick(50), None);
    let a = s.pick(1000).unwrap();
    assert_eq!(a, s.pick(1000).unwrap());
    assert_eq!(a.len(), 100);
    assert!(a.windows(2).all(|w| w[0] < w[1]));
    assert_ne!(
        a,
        PointSampler {
            points: 100,
            seed: 4
        }
        .pick(1000)
        .unwrap()
    );
}

/// A separable toy problem: q = 4 (class 0 ignored), F = k(q+5)+q+1 = 13
/// for k = 1; the label of a point is 1 + argmax of its first three
/// features; 10% of the points are unlabelled (0) with random features.
struct Toy {
    frames: Vec<TrainFrame>,
}

const Q: usize = 4;
const K: usize = 1;
const F: usize = K * (Q + 5) + Q + 1;

fn toy_frame(n: usize, seed: u64) -> TrainFrame {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut features = Vec::with_capacity(n * F);
    let mut labels = Vec::with_capacity(n);
    for _ in 0..n {
        let row: Vec<f32> = (0..F).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let label = if rng.random_range(0..10) == 0 {
            0
        } else {
            let mut best = 0;
            for c in 1..3 {
                if row[c] > row[best] {
                    best = c;
                }
            }
            1 + best as u32
        };
        features.extend(row);
        labels.push(label);
    }
    TrainFrame {
        n,
        cols: F,
        features,
        labels,
        class_weights: None,
        head: Default::default(),
        soft: None,
    }
}

impl TrainSource<TrainFrame> for Toy {
    fn num_frames(&self) -> usize {
        self.frames.len()
    }
    fn load(&self, index: usize, sampler: &PointSampler) -> Result<TrainFrame, SourceError> {
        Ok(sampler.apply(self.frames[index].clone()))
    }
}

fn toy_config(epochs: usize) -> RunConfig {
    RunConfig {
        p2net_version: p2net_models::P2NET_VERSION.into(),
        net: NetConfig {
            q: Q,
            k: K,
            hidden: vec![32, 32],
            neighbours: 1,
            spatial: 0,
            head: Head::Direct,
        },
        train: TrainSettings {
            epochs,
            points: 400,
            lr: 0.01,
            lr_decay: 0.9,
            seed: 11,
            val_stride: 1,
            prefetch: 2,
            frames_per_step: 1,
            class_weights: None,
            augment: ScoreAugment::NONE,
        },
        label_config_fingerprint: "toy-fingerprint".into(),
        train_sequences: vec!["00".into()],
        val_sequences: vec!["01".into()],
        extra: serde_json::Value::Null,
    }
}

fn toy_source() -> Toy {
    Toy {
        frames: (0..6).map(|i| toy_frame(600, 100 + i)).collect(),
    }
}

fn accuracy(net: &FoldedNet, frame: &TrainFrame) -> f64 {
    let probs = net
        .predict_proba(&frame.features, frame.n, frame.cols)
        .unwrap();
    let (mut right, mut total) = (0, 0);
    for (i, row) in probs.chunks(Q).enumerate() {
        if frame.labels[i] == 0 {
            continue;
        }
        let mut best = 1;
        for c in 2..Q {
            if row[c] > row[best] {
                best = c;
            }
        }
        total += 1;
        right += (best as u32 == frame.labels[i]) as usize;
    }
    right as f64 / total as f64
}

fn run_toy(
    dir: &std::path::Path,
    config: &RunConfig,
    resume: bool,
    val: &TrainFrame,
    seen: &RefCell<Vec<Vec<f32>>>,
) -> p2net_models::Result<p2net_models::TrainSummary> {
    let source = toy_source();
    let mut validate = |_epoch: usize, net: &FoldedNet| -> Result<f64, SourceError> {
        seen.borrow_mut()
            .push(net.predict_proba(&val.features, val.n, val.cols)?);
        Ok(accuracy(net, val))
    };
    train(
        dir,
        config,
        resume,
        &Device::flex(),
        &source,
        &mut validate,
        &mut |_| {},
    )
}

#[test]
fn toy_training_fits_and_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let val = toy_frame(500, 999);
    let seen = RefCell::new(Vec::new());
    let config = toy_config(6);
    let summary = run_toy(dir.path(), &config, false, &val, &seen).unwrap();
    for r in &summary.reports {
        println!(
            "epoch {} loss {:.4} lr {:.5} val acc {:.4} {:.2}s",
            r.epoch, r.loss, r.lr, r.val_miou, r.seconds
        );
    }
    let first = &summary.reports[0];
    let last = summary.reports.last().unwrap();
    assert!(
        last.loss < 0.5 * first.loss,
        "loss {} -> {}",
        first.loss,
        last.loss
    );
    assert!(last.val_miou > 0.9, "validation accuracy {}", last.val_miou);
    assert!((summary.reports[2].lr - 0.01 * 0.81).abs() < 1e-12);

    // metrics.csv and config.json.
    let csv = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "epoch,loss,lr,val_miou,seconds,points_per_s,matmul_fraction"
    );
    assert_eq!(lines.len(), 7);
    let cfg = p2net_models::load_run_config(dir.path()).unwrap();
    assert_eq!(cfg, config);

    // last.safetensors reproduces the last epoch's outputs exactly.
    let (_, net) = load_model(dir.path(), Which::Last, Q, "toy-fingerprint").unwrap();
    let probs = net.predict_proba(&val.features, val.n, val.cols).unwrap();
    assert_eq!(&probs, seen.borrow().last().unwrap());
    // best.safetensors is the best epoch's.
    let best = summary.best_epoch.unwrap();
    let (_, net) = load_model(dir.path(), Which::Best, Q, "toy-fingerprint").unwrap();
    let probs = net.predict_proba(&val.features, val.n, val.cols).unwrap();
    assert_eq!(&probs, &seen.borrow()[best]);

    // A model from another label config or q is refused, naming the file.
    let err = load_model(dir.path(), Which::Last, Q, "other").unwrap_err();
    assert!(matches!(err, ModelError::Mismatch { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("config.json") && msg.contains("fingerprint"),
        "{msg}"
    );
    let err = load_model(dir.path(), Which::Last, 20, "toy-fingerprint").unwrap_err();
    assert!(err.to_string().contains("q (number of classes)"), "{err}");

    // A second fresh run into the same directory is refused.
    let err = run_toy(dir.path(), &config, false, &val, &seen).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    // Resuming with other settings is refused.
    let mut other = config.clone();
    other.train.lr = 0.02;
    let err = run_toy(dir.path(), &other, true, &val, &seen).unwrap_err();
    assert!(err.to_string().contains("training settings"), "{err}");
    let mut other = config.clone();
    other.label_config_fingerprint = "x".into();
    let err = run_toy(dir.path(), &other, true, &val, &seen).unwrap_err();
    assert!(err.to_string().contains("fingerprint"), "{err}");
    // Resuming a finished run does nothing.
    let s = run_toy(dir.path(), &config, true, &val, &seen).unwrap();
    assert_eq!(s.start_epoch, 6);
    assert!(s.reports.is_empty());
}

/// Two epochs, then a resume to four, gives the same run as four epochs in
/// one go.
#[test]
fn resume_continues_from_the_last_epoch() {
    let val = toy_frame(300, 555);
    let straight = tempfile::tempdir().unwrap();
    let seen_a = RefCell::new(Vec::new());
    let a = run_toy(straight.path(), &toy_config(4), false, &val, &seen_a).unwrap();

    let split = tempfile::tempdir().unwrap();
    let seen_b = RefCell::new(Vec::new());
    let b1 = run_toy(split.path(), &toy_config(2), false, &val, &seen_b).unwrap();
    assert_eq!(b1.reports.len(), 2);
    // An interrupted epoch leaves a metrics row without progress: dropped.
    let csv_path = split.path().join("metrics.csv");
    let mut csv = std::fs::read_to_string(&csv_path).unwrap();
    csv.push_str("2,9.0,1e-3,0.1,1.0\n");
    std::fs::write(&csv_path, csv).unwrap();
    let b2 = run_toy(split.path(), &toy_config(4), true, &val, &seen_b).unwrap();
    assert_eq!(b2.start_epoch, 2);
    assert_eq!(
        b2.reports.iter().map(|r| r.epoch).collect::<Vec<_>>(),
        vec![2, 3]
    );
    let csv = std::fs::read_to_string(&csv_path).unwrap();
    let epochs: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(epochs, vec!["0", "1", "2", "3"]);

    let (pa, pb) = (seen_a.borrow(), seen_b.borrow());
    assert_eq!(pa.len(), 4);
    assert_eq!(pb.len(), 4);
    let d = max_abs_diff(&pa[3], &pb[3]);
    let exact = pa[3] == pb[3];
    println!(
        "resume vs straight: losses {:?} vs {:?}; max prob diff {d:e}, bit-identical: {exact}",
        a.reports.iter().map(|r| r.loss).collect::<Vec<_>>(),
        b1.reports
            .iter()
            .chain(&b2.reports)
            .map(|r| r.loss)
            .collect::<Vec<_>>()
    );
    assert!(d < 1e-4, "resumed run differs by {d}");
    for (ra, rb) in a.reports.iter().zip(b1.reports.iter().chain(&b2.reports)) {
        assert!((ra.loss - rb.loss).abs() < 1e-4 * ra.loss.max(1.0));
    }
}

/// `frames_per_step = 2`: half the steps, each of two frames' points; the
/// warm-up estimate comes before the first step and counts those steps;
/// the run still fits the toy problem.
#[test]
fn several_frames_per_step() {
    let dir = tempfile::tempdir().unwrap();
    let val = toy_frame(500, 999);
    let mut config = toy_config(6);
    config.train.frames_per_step = 2;
    let source = toy_source();
    let mut events = Vec::new();
    let summary = train(
        dir.path(),
        &config,
        false,
        &Device::flex(),
        &source,
        &mut |_, net: &FoldedNet| Ok(accuracy(net, &val)),
        &mut |ev| match ev {
            p2net_models::TrainEvent::Estimate(e) => {
                assert!(e.seconds_per_step > 0.0 && e.matmul_gflops > 0.0, "{e:?}");
                events.push(format!("estimate {} steps", e.steps_per_epoch));
            }
            p2net_models::TrainEvent::Step { steps, .. } => events.push(format!("step of {steps}")),
            _ => {}
        },
    )
    .unwrap();
    // 6 frames of 600 points, 400 sampled each: 3 steps of 800 points.
    assert_eq!(events[0], "estimate 3 steps");
    assert_eq!(events.len(), 1 + 6 * 3);
    assert!(events[1..].iter().all(|e| e == "step of 3"), "{events:?}");
    let last = summary.reports.last().unwrap();
    assert!(last.val_miou > 0.9, "validation accuracy {}", last.val_miou);
    assert!(last.points_per_s > 0.0);
    assert!(last.matmul_fraction.unwrap() > 0.0);
    // A resume with another frames-per-step is refused: it changes training.
    let mut other = config.clone();
    other.train.frames_per_step = 1;
    let err = run_toy(dir.path(), &other, true, &val, &RefCell::new(Vec::new())).unwrap_err();
    assert!(err.to_string().contains("training settings"), "{err}");
}

/// A pool-residual network's correction weighted by `w`: the logits are the
/// pool's plus `w` times the correction, so weight 0 does not depend on the
/// correction's outputs at all and weight 0.5 is halfway between 0 and 1.
#[test]
fn correction_weight_scales_the_correction_alone() {
    use burn::module::Param;
    use burn::tensor::TensorData;
    let seed = 11;
    println!("seed {seed}");
    let config = NetConfig {
        q: 4,
        k: 2,
        hidden: vec![8],
        neighbours: 1,
        spatial: 2,
        head: Head::PoolResidual,
    };
    let device = Device::flex();
    let groups = 5; // 2 previous frames, 2 spatial, the own scores
    assert_eq!(config.widths(), vec![config.input_dim(), 8, groups + 4]);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let random_last = |net: &P2Net, rng: &mut ChaCha8Rng, correction: f32| {
        let mut net = net.clone();
        let w: Vec<f32> = (0..8 * (groups + 4))
            .map(|i| {
                let v = rng.random_range(-0.5..0.5f32);
                if i % (groups + 4) >= groups {
                    v * correction
                } else {
                    v
                }
            })
            .collect();
        net.layers[1].weight = Param::from_tensor(Tensor::from_data(
            TensorData::new(w, [8, groups + 4]),
            &device,
        ));
        net
    };
    let base = P2Net::new(&config, &device, seed).unwrap();
    // Same pool weights (same draws), corrections 1x and 3x.
    let a = random_last(&base, &mut ChaCha8Rng::seed_from_u64(seed), 1.0);
    let b = random_last(&base, &mut ChaCha8Rng::seed_from_u64(seed), 3.0);
    let n = 50;
    let cols = config.input_dim();
    let x: Vec<f32> = (0..n * cols)
        .map(|_| rng.random_range(0.0..1.0f32))
        .collect();
    let logits = |net: &P2Net, w: f32| {
        net.with_correction_weight(&config, w)
            .fold(&config)
            .predict_logits(&x, n, cols)
            .unwrap()
    };
    let (a0, a1, a_half) = (logits(&a, 0.0), logits(&a, 1.0), logits(&a, 0.5));
    assert_eq!(a0, logits(&b, 0.0), "weight 0 ignores the correction");
    assert!(a0.iter().zip(&a1).any(|(u, v)| (u - v).abs() > 1e-3));
    for ((u, v), h) in a0.iter().zip(&a1).zip(&a_half) {
        assert!((0.5 * (u + v) - h).abs() < 1e-4, "{u} {v} {h}");
    }
    // 3x the correction at weight 1/3 is the 1x network at weight 1.
    for (u, v) in logits(&b, 1.0 / 3.0).iter().zip(&a1) {
        assert!((u - v).abs() < 1e-4, "{u} {v}");
    }
}
