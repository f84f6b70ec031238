//! The streaming feature builder against the independent reference.

mod common;

use common::*;
use glam::DMat4;
use p2net_kitti::{Scan, Scores};
use p2net_temporal::{FeatureStream, TemporalError, feature_column_names, feature_columns};
use rand::Rng;

fn frames(seed: u64, count: usize, q: usize, n: impl Fn(usize) -> usize) -> Vec<TestFrame> {
    let mut r = rng(seed);
    (0..count)
        .map(|i| {
            let n = n(i);
            TestFrame {
                world_from_velo: random_pose(&mut r, i),
                scan: random_scan(&mut r, n),
                scores: random_scores(&mut r, n, q),
            }
        })
        .collect()
}

fn run(frames: &[TestFrame], k: usize, what: &str) {
    let q = frames[0].scores.q;
    let mut stream = FeatureStream::new(k);
    for t in 0..frames.len() {
        let f = &frames[t];
        let got = stream.push(f.world_from_velo, &f.scan, &f.scores).unwrap();
        assert_eq!(got.n, f.scan.len());
        assert_eq!(got.cols, feature_columns(q, k));
        let (want, cols, ties) = reference_features(frames, t, k);
        let tied = assert_features_match(
            &got,
            &want,
            cols,
            k,
            q,
            &ties,
            &format!("{what}, K = {k}, frame {t}"),
        );
        println!(
            "{what}, K = {k}, frame {t}: {} points match ({tied} near ties)",
            got.n
        );
        // The stream's correspondences: the right frames, distances agree.
        let step = stream.last_step().unwrap();
        for (j, slot) in step.correspondences.slots.iter().enumerate() {
            let u = t.saturating_sub(j + 1);
            assert_eq!(slot.frames_back, t - u, "frame {t} slot {j}");
            assert_eq!(slot.frame.len(), frames[u].scan.len());
        }
    }
}

#[test]
fn columns() {
    assert_eq!(feature_columns(20, 2), 3 * 20 + 11);
    assert_eq!(feature_columns(20, 3), 3 * 25 + 21);
    let names = feature_column_names(3, 2);
    assert_eq!(names.len(), feature_columns(3, 2));
    assert_eq!(
        &names[..6],
        ["u1.dx", "u1.dy", "u1.dz", "u1.r_nn", "u1.d", "u1.c0"]
    );
    assert_eq!(names[8], "u2.dx");
    assert_eq!(&names[16..], ["r_t", "c0", "c1", "c2"]);
}

#[test]
fn matches_reference_k2_and_k3() {
    for k in [2, 3] {
        let f = frames(100 + k as u64, 6, 5, |i| 1500 + 37 * i);
        run(&f, k, "random frames");
    }
}

#[test]
fn frame_zero_uses_itself() {
    let f = frames(7, 1, 4, |_| 800);
    let mut stream = FeatureStream::new(2);
    let got = stream
        .push(f[0].world_from_velo, &f[0].scan, &f[0].scores)
        .unwrap();
    let q = 4;
    for i in 0..got.n {
        let row = got.row(i);
        for j in 1..=2 {
            let o = got.prev_block(j);
            assert_eq!(&row[o..o + 3], [0.0, 0.0, 0.0]);
            assert_eq!(row[o + 3], f[0].scan.remission[i]);
            assert_eq!(row[o + 4], 0.0);
            assert_eq!(&row[o + 5..o + 5 + q], f[0].scores.row(i));
        }
        assert_eq!(row[got.own_block()], f[0].scan.remission[i]);
    }
}

#[test]
fn with_duplicates_and_a_one_point_frame() {
    // Frame 0 has one point; later frames hold every point three times
    // (same remission and scores), as merged or repeated returns do.
    let mut f = frames(21, 5, 3, |i| if i == 0 { 1 } else { 400 });
    for fr in f.iter_mut().skip(1) {
        let s = fr.scan.clone();
        let sc = fr.scores.clone();
        let mut xyz = Vec::new();
        let mut rem = Vec::new();
        let mut data = Vec::new();
        for _ in 0..3 {
            xyz.extend_from_slice(&s.xyz);
            rem.extend_from_slice(&s.remission);
            data.extend_from_slice(&sc.data);
        }
        let n = xyz.len();
        fr.scan = Scan {
            xyz,
            remission: rem,
        };
        fr.scores = Scores::new(n, sc.q, data);
    }
    run(&f, 2, "duplicates, frame 0 one point");
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let f = frames(31, 2, 3, |_| 100);
    let mut stream = FeatureStream::new(2);
    let empty = stream.push(
        DMat4::IDENTITY,
        &Scan::default(),
        &Scores::new(0, 3, vec![]),
    );
    assert!(
        matches!(empty, Err(TemporalError::EmptyFrame { .. })),
        "{empty:?}"
    );
    let short = Scores::new(99, 3, vec![0.1; 297]);
    let e = stream
        .push(f[0].world_from_velo, &f[0].scan, &short)
        .unwrap_err();
    assert!(e.to_string().contains("99 score rows"), "{e}");
    let mut nan = f[0].scores.clone();
    nan.data[5] = f32::NAN;
    let e = stream
        .push(f[0].world_from_velo, &f[0].scan, &nan)
        .unwrap_err();
    assert!(e.to_string().contains("non-finite"), "{e}");
    stream
        .push(f[0].world_from_velo, &f[0].scan, &f[0].scores)
        .unwrap();
    let mut r = rng(32);
    let other_q = random_scores(&mut r, 100, 4);
    let e = stream
        .push(f[1].world_from_velo, &f[1].scan, &other_q)
        .unwrap_err();
    assert!(e.to_string().contains("4 classes"), "{e}");
    let mut nan_xyz = f[0].scan.clone();
    nan_xyz.xyz[3][1] = f32::NAN;
    let e = stream
        .push(f[0].world_from_velo, &nan_xyz, &f[0].scores)
        .unwrap_err();
    assert!(e.to_string().contains("point 3 has a non-finite"), "{e}");
    assert!(FeatureStream::try_new(0).is_err());
    let _ = r.random::<u8>();
}
