//! Features of frames read from a small SemanticKITTI-layout dataset
//! (written with p2net-kitti's writers), checked against the reference;
//! bad score files are refused naming the file.

mod common;

use std::path::Path;

use common::*;
use glam::{DMat4, DVec3, DVec4};
use p2net_kitti::{
    Calib, Dataset, ScoreDtype, Scores, write_calib, write_poses, write_scan, write_scores,
};
use p2net_temporal::{
    FeatureLayout, FeatureStream, TemporalError, features_for_frame, step_for_frame,
};

/// KITTI's Velodyne-to-camera axes (x_cam = -y_velo, y_cam = -z_velo,
/// z_cam = x_velo) with a small offset, as in calib.txt.
fn cam_from_velo() -> DMat4 {
    DMat4::from_cols(
        DVec4::new(0.0, 0.0, 1.0, 0.0),
        DVec4::new(-1.0, 0.0, 0.0, 0.0),
        DVec4::new(0.0, -1.0, 0.0, 0.0),
        DVec4::new(-0.004, -0.076, -0.27, 1.0),
    )
}

fn write_dataset(root: &Path, scores_root: &Path, frames: &[TestFrame]) {
    let dir = root.join("sequences/00");
    for (i, f) in frames.iter().enumerate() {
        write_scan(&dir.join(format!("velodyne/{i:06}.bin")), &f.scan).unwrap();
        write_scores(
            &scores_root.join(format!("sequences/00/scores/{i:06}.npy")),
            &f.scores,
            ScoreDtype::F32,
        )
        .unwrap();
    }
    let tr = cam_from_velo();
    let cam_poses: Vec<DMat4> = frames
        .iter()
        .map(|f| tr * f.world_from_velo * tr.inverse())
        .collect();
    write_poses(&dir.join("poses.txt"), &cam_poses).unwrap();
    let p = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    write_calib(&dir.join("calib.txt"), &Calib::new(tr, [p; 4])).unwrap();
}

#[test]
fn features_from_files_match_reference_and_stream() {
    let mut r = rng(40);
    let q = 6;
    let mut frames: Vec<TestFrame> = (0..5)
        .map(|i| {
            let n = 700 + 11 * i;
            TestFrame {
                world_from_velo: random_pose(&mut r, i),
                scan: random_scan(&mut r, n),
                scores: random_scores(&mut r, n, q),
            }
        })
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let (root, scores_root) = (tmp.path().join("data"), tmp.path().join("scores"));
    write_dataset(&root, &scores_root, &frames);
    let ds = Dataset::open(&root).unwrap();
    let scores = Dataset::open(&scores_root).unwrap();
    let seq = ds.sequence("00").unwrap();
    let poses = seq.poses().unwrap();
    // The reference sees the poses as read back (through Tr and poses.txt).
    for (i, f) in frames.iter_mut().enumerate() {
        f.world_from_velo = poses.world_from_velo(i);
    }
    for k in [2, 3] {
        let mut stream = FeatureStream::new(k);
        for t in 0..frames.len() {
            let one_off = features_for_frame(
                &seq,
                &poses,
                Some(&scores),
                t as u32,
                &FeatureLayout::paper(k),
                q,
            )
            .unwrap();
            let f = &frames[t];
            let streamed = stream.push(f.world_from_velo, &f.scan, &f.scores).unwrap();
            assert_eq!(
                one_off, streamed,
                "K = {k}, frame {t}: one-off and stream differ"
            );
            let (want, cols, ties) = reference_features(&frames, t, k);
            let tied = assert_features_match(
                &one_off,
                &want,
                cols,
                k,
                q,
                &ties,
                &format!("file frame {t}, K = {k}"),
            );
            println!(
                "K = {k}, frame {t}: {} x {} match the reference ({tied} near ties)",
                one_off.n, one_off.cols
            );
        }
    }
    // Alignment: with the true poses, a static world point seen from two
    // frames lines up (T_t^-1 T_u moves frame u's view of it onto frame t's).
    let w = DVec3::new(5.0, 3.0, 1.0);
    let in_u = poses.world_from_velo(1).inverse().transform_point3(w);
    let in_t = poses.world_from_velo(3).inverse().transform_point3(w);
    let step = step_for_frame(&seq, &poses, Some(&scores), 3, &FeatureLayout::paper(2), q).unwrap();
    let slot = &step.correspondences.slots[1]; // t-2 = frame 1
    assert_eq!(slot.frames_back, 2);
    assert!((slot.t_from_u.transform_point3(in_u) - in_t).length() < 1e-9);
}

#[test]
fn bad_score_files_are_refused_naming_the_file() {
    let mut r = rng(41);
    let q = 4;
    let frames: Vec<TestFrame> = (0..3)
        .map(|i| TestFrame {
            world_from_velo: random_pose(&mut r, i),
            scan: random_scan(&mut r, 200),
            scores: random_scores(&mut r, 200, q),
        })
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let (root, scores_root) = (tmp.path().join("data"), tmp.path().join("scores"));
    write_dataset(&root, &scores_root, &frames);
    let ds = Dataset::open(&root).unwrap();
    let scores = Dataset::open(&scores_root).unwrap();
    let seq = ds.sequence("00").unwrap();
    let poses = seq.poses().unwrap();
    let f1 = scores.frame_path("00", "scores", 1, "npy");

    // q from the label config differs from the file's.
    let e = features_for_frame(&seq, &poses, Some(&scores), 2, &FeatureLayout::paper(2), 20)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("scores/000002.npy") && e.contains("20 train ids"),
        "{e}"
    );

    // Wrong number of rows in a previous frame's file.
    write_scores(
        &f1,
        &Scores::new(199, q, vec![0.25; 199 * q]),
        ScoreDtype::F32,
    )
    .unwrap();
    let e = features_for_frame(&seq, &poses, Some(&scores), 2, &FeatureLayout::paper(2), q)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&f1.display().to_string()) && e.contains("199 rows"),
        "{e}"
    );

    // Non-finite values.
    let mut bad = frames[1].scores.clone();
    bad.data[17] = f32::INFINITY;
    write_scores(&f1, &bad, ScoreDtype::F32).unwrap();
    let e = features_for_frame(&seq, &poses, Some(&scores), 1, &FeatureLayout::paper(2), q)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&f1.display().to_string()) && e.contains("non-finite"),
        "{e}"
    );

    // A missing file.
    std::fs::remove_file(&f1).unwrap();
    let e = features_for_frame(&seq, &poses, Some(&scores), 1, &FeatureLayout::paper(2), q)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&f1.display().to_string()), "{e}");

    // Frame 0 only needs frame 0.
    features_for_frame(&seq, &poses, Some(&scores), 0, &FeatureLayout::paper(2), q).unwrap();

    // An empty scan is a clear error naming the file.
    let empty = seq.scan_path(0);
    std::fs::write(&empty, b"").unwrap();
    let e = features_for_frame(&seq, &poses, None, 0, &FeatureLayout::paper(2), q).unwrap_err();
    assert!(matches!(e, TemporalError::EmptyFrame { .. }), "{e}");
    assert!(e.to_string().contains(&empty.display().to_string()), "{e}");

    // A frame that does not exist.
    let e = features_for_frame(&seq, &poses, None, 9, &FeatureLayout::paper(2), q)
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 9"), "{e}");
}
