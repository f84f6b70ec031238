//! The non-learned baselines on hand-made frames.

mod common;

use glam::{DMat4, DVec3};
use p2net_kitti::{Scan, Scores};
use p2net_temporal::{CorrespondenceStream, KnnVote, KnnVoteMode, knn_vote, knn_vote_points};

fn scan(xyz: Vec<[f32; 3]>) -> Scan {
    let n = xyz.len();
    Scan {
        xyz,
        remission: vec![0.5; n],
    }
}

#[test]
fn temporal_vote_averages_close_neighbours_only() {
    // Frame 0: points at x = 0 and x = 10, class 0 and class 1.
    // Frame 1 (moved 1 m forward: its x = 0 is frame 0's x = 1): a point
    // at x = -0.9 (0.1 m from frame 0's first point) and one at x = 5
    // (far from both).
    let mut s = CorrespondenceStream::new(2).unwrap();
    let f0 = scan(vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]);
    let c0 = Scores::new(2, 2, vec![1.0, 0.0, 0.0, 1.0]);
    let step0 = s.push("f0", DMat4::IDENTITY, f0, c0.clone()).unwrap();
    // Frame 0 alone: nothing to vote with.
    assert_eq!(step0.temporal_vote(0.5), c0);
    let f1 = scan(vec![[-0.9, 0.0, 0.0], [5.0, 0.0, 0.0]]);
    let c1 = Scores::new(2, 2, vec![0.0, 1.0, 0.0, 1.0]);
    let step1 = s
        .push(
            "f1",
            DMat4::from_translation(DVec3::new(1.0, 0.0, 0.0)),
            f1,
            c1,
        )
        .unwrap();
    let nb = &step1.correspondences.slots[0].neighbours;
    assert_eq!(nb.index, [0, 1]);
    assert!((nb.dist2[0] - 0.01).abs() < 1e-5);
    // Slot 2 is frame 0 again (before the start): counted once.
    let v = step1.temporal_vote(0.5);
    assert_eq!(v.row(0), [0.5, 0.5]);
    assert_eq!(v.row(1), [0.0, 1.0]);
    // With a large cut-off the far neighbour joins.
    let v = step1.temporal_vote(100.0);
    assert_eq!(v.row(1), [0.0, 1.0]);
}

#[test]
fn knn_vote_fixes_an_isolated_outlier() {
    // A row of 9 points, class 0, with one point in the middle labelled 1.
    let xyz: Vec<[f32; 3]> = (0..9).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
    let mut data = Vec::new();
    for i in 0..9 {
        data.extend_from_slice(if i == 4 { &[0.2, 0.8] } else { &[0.9, 0.1] });
    }
    let sc = Scores::new(9, 2, data);
    for mode in [KnnVoteMode::Label, KnnVoteMode::Mean] {
        let p = KnnVote {
            k: 5,
            cutoff: 1.0,
            mode,
        };
        let out = knn_vote_points(&xyz, &sc, &p).unwrap();
        assert!(out.row(4)[0] > out.row(4)[1], "{mode:?}: {:?}", out.row(4));
        assert!(out.row(0)[0] > out.row(0)[1]);
        for i in 0..9 {
            let s: f32 = out.row(i).iter().sum();
            assert!((s - 1.0).abs() < 1e-5, "{mode:?} row {i} sums to {s}");
        }
    }
    // Cut-off below the spacing: every point votes alone.
    let p = KnnVote {
        k: 5,
        cutoff: 0.05,
        mode: KnnVoteMode::Mean,
    };
    let out = knn_vote_points(&xyz, &sc, &p).unwrap();
    for i in 0..9 {
        for (a, b) in out.row(i).iter().zip(sc.row(i)) {
            assert!((a - b).abs() < 1e-6);
        }
    }
    // Through a stream frame (reuses its tree).
    let mut s = CorrespondenceStream::new(1).unwrap();
    let step = s
        .push("f", DMat4::IDENTITY, scan(xyz.clone()), sc.clone())
        .unwrap();
    assert_eq!(
        knn_vote(&step.current, &KnnVote::default()),
        knn_vote_points(&xyz, &sc, &KnnVote::default()).unwrap()
    );
}
