//! The online Refiner on hand-made frames: the temporal vote worked out by
//! hand (which also pins the pose convention), reset, every bad-input error
//! with the refiner still usable after it, KITTI poses, and real KITTI
//! frames (../shared/realdata, read in place).

use glam::{DMat4, DVec3};
use p2net_infer::{FoldedLayer, FoldedNet};
use p2net_kitti::{LabelConfig, Scan, Scores};
use p2net_refiner::{
    InputFrame, Method, Refiner, RefinerError, RefinerOptions, check_rigid, world_from_velo_kitti,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const Q: usize = 20;

fn options(method: Method) -> RefinerOptions {
    RefinerOptions {
        method,
        prev: 1,
        ..RefinerOptions::default()
    }
}

/// `n` random points within a 20 m cube, spaced so that nearest
/// neighbours are unambiguous, and random probabilities.
fn random_frame(rng: &mut ChaCha8Rng, n: usize) -> (Scan, Scores) {
    let xyz: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [
                rng.random_range(-10.0..10.0),
                rng.random_range(-10.0..10.0),
                rng.random_range(-2.0..2.0),
            ]
        })
        .collect();
    let remission = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
    let mut data = Vec::with_capacity(n * Q);
    for _ in 0..n {
        let row: Vec<f32> = (0..Q).map(|_| rng.random_range(0.01..1.0)).collect();
        let s: f32 = row.iter().sum();
        data.extend(row.iter().map(|v| v / s));
    }
    (Scan { xyz, remission }, Scores::new(n, Q, data))
}

fn argmax_raw(config: &LabelConfig, row: &[f32]) -> u32 {
    let mut best = 1;
    for c in 2..row.len() {
        if row[c] > row[best] {
            best = c;
        }
    }
    config.train_to_raw(best)
}

#[test]
fn temporal_vote_by_hand_and_the_pose_convention() {
    let seed = 11;
    println!("seed {seed}");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (scan0, s0) = random_frame(&mut rng, 50);
    let (_, s1) = random_frame(&mut rng, 50);
    // The LiDAR moves 3 m forward: the same world points are 3 m closer in
    // x in frame 1's coordinates.
    let world_from_velo1 = DMat4::from_translation(DVec3::new(3.0, 0.0, 0.0));
    let scan1 = Scan {
        xyz: scan0.xyz.iter().map(|p| [p[0] - 3.0, p[1], p[2]]).collect(),
        remission: scan0.remission.clone(),
    };
    // 0.1 m: random points are metres apart, so only the true counterpart
    // of a point can be that close.
    let vote = RefinerOptions {
        max_dist: 0.1,
        ..options(Method::TemporalVote)
    };
    let mut r = Refiner::load(None, vote.clone()).unwrap();
    let first = r
        .push(InputFrame::new(scan0.clone(), s0.clone(), DMat4::IDENTITY))
        .unwrap();
    // Frame 0 has no previous frame: its own scores.
    assert_eq!(first.probs, s0);
    let second = r
        .push(InputFrame::new(scan1.clone(), s1.clone(), world_from_velo1))
        .unwrap();
    let config = LabelConfig::semantic_kitti();
    for i in 0..50 {
        for c in 0..Q {
            let want = (s1.row(i)[c] + s0.row(i)[c]) / 2.0;
            assert!((second.probs.row(i)[c] - want).abs() < 1e-6, "point {i}");
        }
        assert_eq!(second.labels[i], argmax_raw(&config, second.probs.row(i)));
        assert_eq!(
            second.labels[i],
            config.train_to_raw(second.train_ids[i] as usize)
        );
    }
    // The pose applied the wrong way round puts every neighbour 6 m away,
    // beyond max_dist: nothing is averaged.
    let mut wrong = Refiner::load(None, vote).unwrap();
    wrong
        .push(InputFrame::new(scan0, s0, DMat4::IDENTITY))
        .unwrap();
    let w = wrong
        .push(InputFrame::new(
            scan1,
            s1.clone(),
            world_from_velo1.inverse(),
        ))
        .unwrap();
    assert_eq!(w.probs, s1);
}

#[test]
fn none_keeps_the_scores_and_knn_vote_sees_one_frame() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (scan, s) = random_frame(&mut rng, 40);
    let mut none = Refiner::load(None, options(Method::None)).unwrap();
    let out = none
        .push(InputFrame::new(scan.clone(), s.clone(), DMat4::IDENTITY))
        .unwrap();
    assert_eq!(out.probs, s);
    let mut knn = Refiner::load(None, options(Method::KnnVote)).unwrap();
    let a = knn
        .push(InputFrame::new(scan.clone(), s.clone(), DMat4::IDENTITY))
        .unwrap();
    // Single-frame: a different history gives the same result.
    let (other, so) = random_frame(&mut rng, 40);
    knn.push(InputFrame::new(other, so, DMat4::IDENTITY))
        .unwrap();
    let b = knn
        .push(InputFrame::new(scan.clone(), s.clone(), DMat4::IDENTITY))
        .unwrap();
    assert_eq!(a.probs, b.probs);
    let direct = p2net_temporal::knn_vote_points(&scan.xyz, &s, &Default::default()).unwrap();
    assert_eq!(a.probs, direct);
    assert_eq!(knn.prev_frames(), 0);
}

/// A P²Net of random weights (K = 2), folded.
fn random_net(seed: u64) -> FoldedNet {
    random_net_for(seed, p2net_temporal::feature_columns(Q, 2))
}

fn random_net_for(seed: u64, f: usize) -> FoldedNet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dims = [f, 16, Q];
    let layers = dims
        .windows(2)
        .map(|d| FoldedLayer {
            d_in: d[0],
            d_out: d[1],
            weight: (0..d[0] * d[1])
                .map(|_| rng.random_range(-0.5..0.5))
                .collect(),
            bias: (0..d[1]).map(|_| rng.random_range(-0.1..0.1)).collect(),
        })
        .collect();
    FoldedNet::new(layers)
}

fn bad_frames(good: &InputFrame) -> Vec<(&'static str, InputFrame)> {
    let mut out = Vec::new();
    let mut f = good.clone();
    f.scan = Scan::default();
    f.scores = Scores::new(0, Q, vec![]);
    out.push(("empty", f));
    let mut f = good.clone();
    let n = f.scan.len();
    f.scores = Scores::new(n, Q - 1, vec![0.1; n * (Q - 1)]);
    out.push(("wrong q", f));
    let mut f = good.clone();
    f.scores = Scores::new(n - 1, Q, vec![0.05; (n - 1) * Q]);
    out.push(("rows", f));
    let mut f = good.clone();
    f.scan.xyz[3][1] = f32::NAN;
    out.push(("nan point", f));
    let mut f = good.clone();
    f.scan.remission[2] = f32::INFINITY;
    out.push(("inf remission", f));
    let mut f = good.clone();
    f.scores.data[7] = f32::NAN;
    out.push(("nan score", f));
    let mut f = good.clone();
    f.world_from_velo = Some(DMat4::from_scale(DVec3::splat(2.0)));
    out.push(("scaled pose", f));
    let mut f = good.clone();
    f.world_from_velo = Some(DMat4::from_scale(DVec3::new(1.0, 1.0, -1.0)));
    out.push(("reflection", f));
    let mut f = good.clone();
    f.world_from_velo.as_mut().unwrap().x_axis.w = 0.5;
    out.push(("projective row", f));
    let mut f = good.clone();
    f.world_from_velo.as_mut().unwrap().w_axis.x = f64::NAN;
    out.push(("nan pose", f));
    out
}

fn expect_kind(name: &str, e: &RefinerError) {
    let ok = match name {
        "empty" => matches!(e, RefinerError::EmptyFrame { .. }),
        "wrong q" => matches!(
            e,
            RefinerError::WrongClasses {
                got: 19,
                expected: 20,
                ..
            }
        ),
        "rows" => matches!(e, RefinerError::Shape { .. }),
        "nan point" | "inf remission" | "nan score" => matches!(e, RefinerError::NonFinite { .. }),
        _ => matches!(e, RefinerError::NotRigid { .. }),
    };
    assert!(ok, "{name}: unexpected error {e:?}");
    // Errors name the frame.
    assert!(e.to_string().contains("frame"), "{name}: {e}");
}

#[test]
fn bad_input_is_a_typed_error_and_the_refiner_stays_usable() {
    let seed = 23;
    println!("seed {seed}");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let frames: Vec<InputFrame> = (0..4)
        .map(|t| {
            let (scan, s) = random_frame(&mut rng, 60);
            let pose = DMat4::from_rotation_z(0.05 * t as f64)
                * DMat4::from_translation(DVec3::new(0.4 * t as f64, 0.0, 0.0));
            InputFrame::new(scan, s, pose)
        })
        .collect();
    let make = |m: Method| match m {
        Method::P2net => Refiner::with_network(
            random_net(3),
            p2net_temporal::FeatureLayout::paper(2),
            options(m),
        )
        .unwrap(),
        m => Refiner::load(None, options(m)).unwrap(),
    };
    for method in Method::ALL {
        // Reference: the good frames only.
        let mut clean = make(method);
        let want: Vec<_> = frames
            .iter()
            .map(|f| clean.push(f.clone()).unwrap())
            .collect();
        // The same with every kind of bad frame pushed before each good one.
        let mut r = make(method);
        for (t, f) in frames.iter().enumerate() {
            for (name, bad) in bad_frames(f) {
                let e = r.push(bad).expect_err(name);
                expect_kind(name, &e);
            }
            assert_eq!(r.pushed(), t, "{method}: a bad frame was counted");
            let got = r.push(f.clone()).unwrap();
            assert_eq!(got.probs, want[t].probs, "{method} frame {t}");
            assert_eq!(got.labels, want[t].labels, "{method} frame {t}");
        }
        // reset: the next frame is a first frame again.
        r.reset();
        let again = r.push(frames[0].clone()).unwrap();
        assert_eq!(again.probs, want[0].probs, "{method} after reset");
    }
}

#[test]
fn p2net_needs_a_model_and_bad_options_are_refused() {
    let e = Refiner::load(None, options(Method::P2net)).unwrap_err();
    assert!(matches!(e, RefinerError::NeedsModel(Method::P2net)), "{e}");
    let e = Refiner::load(
        None,
        RefinerOptions {
            prev: 0,
            ..options(Method::TemporalVote)
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("previous frame"), "{e}");
    let e = Refiner::load(Some("/nonexistent/run".as_ref()), options(Method::P2net)).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/run"), "{e}");
    assert!(e.is_io(), "a missing run directory is a file error: {e:?}");
    assert!("median".parse::<Method>().is_err());
    for m in Method::ALL {
        assert_eq!(m.name().parse::<Method>().unwrap(), m);
    }
}

#[test]
fn kitti_pose_is_tr_inverse_p_tr() {
    let tr = DMat4::from_rotation_x(-std::f64::consts::FRAC_PI_2)
        * DMat4::from_translation(DVec3::new(0.1, -0.2, 0.3));
    let p = DMat4::from_translation(DVec3::new(1.0, 2.0, 5.0)) * DMat4::from_rotation_y(0.3);
    let got = world_from_velo_kitti(p, tr);
    let want = tr.inverse() * p * tr;
    assert!(got.abs_diff_eq(want, 1e-12));
    // A point: velo -> cam (Tr), cam -> world cam (P), world cam -> world velo (Tr^-1).
    let x = DVec3::new(4.0, -1.0, 0.5);
    let by_steps = tr
        .inverse()
        .transform_point3(p.transform_point3(tr.transform_point3(x)));
    assert!(got.transform_point3(x).abs_diff_eq(by_steps, 1e-12));
}

#[test]
fn real_kitti_poses_are_rigid_and_frames_refine() {
    let Some(root) = p2net_testkit::mini_kitti("real_kitti_poses_are_rigid_and_frames_refine")
    else {
        return;
    };
    let ds = p2net_kitti::Dataset::open(&root).unwrap();
    for id in ["00", "01"] {
        let seq = ds.sequence(id).unwrap();
        let poses = seq.poses().unwrap();
        for i in 0..poses.len() {
            check_rigid("real pose", &poses.world_from_velo(i)).unwrap();
        }
        // Real scans (KITTI, CC BY-NC-SA) with uniform scores through the
        // temporal vote: uniform in, uniform out, every point labelled.
        let mut r = Refiner::load(None, options(Method::TemporalVote)).unwrap();
        for &f in seq.frames.iter().take(3) {
            let scan = seq.read_scan(f).unwrap();
            let n = scan.len();
            let s = p2net_temporal::uniform_scores(n, Q);
            let out = r
                .push(InputFrame::new(scan, s, poses.world_from_velo(f as usize)))
                .unwrap();
            assert_eq!(out.labels.len(), n);
            assert!(
                out.probs
                    .data
                    .iter()
                    .all(|v| (v - 1.0 / Q as f32).abs() < 1e-6)
            );
        }
    }
}

/// A network for a variant feature (more neighbours, spatial ones): the
/// refiner builds that feature, the same as the feature stream of the
/// layout followed by the network; a network of another width is refused.
#[test]
fn variant_network_gets_its_feature() {
    use p2net_temporal::{FeatureLayout, FeatureStream};
    let seed = 41;
    println!("seed {seed}");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let layout = FeatureLayout {
        prev: 2,
        neighbours: 2,
        spatial: 3,
    };
    let net = random_net_for(7, layout.columns(Q));
    let mut refiner = Refiner::with_network(net.clone(), layout, options(Method::P2net)).unwrap();
    assert_eq!(refiner.layout(), layout);
    assert_eq!(refiner.prev_frames(), 2);
    let mut stream = FeatureStream::with_layout(layout).unwrap();
    for t in 0..4 {
        let (scan, s) = random_frame(&mut rng, 80);
        let pose = DMat4::from_translation(DVec3::new(0.3 * t as f64, 0.0, 0.0));
        let f = stream.push(pose, &scan, &s).unwrap();
        assert_eq!(f.cols, (2 * 2 + 3) * (Q + 5) + Q + 1);
        let want = net.predict_proba(&f.data, f.n, f.cols).unwrap();
        let got = refiner.push(InputFrame::new(scan, s, pose)).unwrap();
        assert_eq!(got.probs.data, want, "frame {t}");
    }
    let e = Refiner::with_network(random_net(3), layout, options(Method::P2net)).unwrap_err();
    assert!(e.to_string().contains("feature columns"), "{e}");
}

/// With a skip rule the refiner decides the skipped points first and
/// builds features (and searches spatial neighbours) for the others only;
/// the result must be what the rule gives on the whole feature matrix, bit
/// for bit, in fp32 and int8, with some points skipped and some not.
#[test]
fn skip_rule_decided_first_gives_what_the_whole_matrix_gives() {
    use p2net_infer::{
        ActivationRanges, Calibration, InferenceNet, InferenceOptions, Precision, SkipChoice,
        SkipMode, SkipRule,
    };
    use p2net_temporal::{FeatureLayout, FeatureStream};
    let seed = 43;
    println!("seed {seed}");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let layout = FeatureLayout {
        prev: 2,
        neighbours: 1,
        spatial: 4,
    };
    let n = 400;
    // One scene seen from a moving pose: points keep their class, most
    // with a confident segmenter, so that the rule skips some.
    let (scene, _) = random_frame(&mut rng, n);
    let class: Vec<usize> = (0..n).map(|_| rng.random_range(1..Q)).collect();
    let frames: Vec<(Scan, Scores, DMat4)> = (0..5)
        .map(|t| {
            let pose = DMat4::from_translation(DVec3::new(0.2 * t as f64, 0.0, 0.0));
            let mut scan = scene.clone();
            for p in &mut scan.xyz {
                p[0] -= 0.2 * t as f32;
                p[1] += rng.random_range(-0.02..0.02);
            }
            let mut data = vec![0.0f32; n * Q];
            for (i, row) in data.chunks_exact_mut(Q).enumerate() {
                let top = rng.random_range(0.3..1.0f32);
                row.fill((1.0 - top) / (Q - 1) as f32);
                row[class[i]] = top;
            }
            (scan, Scores::new(n, Q, data), pose)
        })
        .collect();
    let fp32 = random_net_for(9, layout.columns(Q));
    let mut ranges = ActivationRanges::zeros(&fp32);
    let mut stream = FeatureStream::with_layout(layout).unwrap();
    let whole: Vec<_> = frames
        .iter()
        .map(|(scan, s, pose)| stream.push(*pose, scan, s).unwrap())
        .collect();
    for f in &whole {
        ranges.observe(&fp32, &f.data, f.n).unwrap();
    }
    let calibration = Calibration {
        p2net_version: "test".into(),
        weights: "memory".into(),
        weights_checksum: "0".into(),
        sequences: Vec::new(),
        frames: whole.len(),
        points: (n * whole.len()) as u64,
        ranges,
        int8_agreement: None,
        int8_activation_max: Some(p2net_infer::ACTIVATION_MAX),
        skip: SkipChoice {
            rule: Some(SkipRule {
                min_confidence: 0.6,
                max_dist: 0.5,
            }),
            full_miou: 0.0,
            tolerance: 0.0,
            min_agreement: 0.0,
            trials: Vec::new(),
        },
    };
    for precision in [Precision::Fp32, Precision::Int8] {
        let options = InferenceOptions {
            precision,
            skip: SkipMode::Auto,
        };
        let net = InferenceNet::new(fp32.clone(), 2, Some(&calibration), &options).unwrap();
        assert!(net.skip_rule().is_some());
        let mut refiner =
            Refiner::with_inference_net(net.clone(), layout, self::options(Method::P2net)).unwrap();
        let (mut skipped, mut scored) = (0, 0);
        for (t, ((scan, s, pose), f)) in frames.iter().zip(&whole).enumerate() {
            let want = net.refine(&f.data, f.n, f.cols).unwrap();
            let got = refiner
                .push(InputFrame::new(scan.clone(), s.clone(), *pose))
                .unwrap();
            assert_eq!(got.probs.data, want.probs, "{precision:?} frame {t}");
            assert_eq!(got.skipped, want.skipped, "{precision:?} frame {t}");
            skipped += got.skipped;
            scored += n - got.skipped;
        }
        println!("{precision:?}: {skipped} points skipped, {scored} scored");
        assert!(
            skipped > 100 && scored > 100,
            "{skipped} skipped, {scored} scored"
        );
    }
}
