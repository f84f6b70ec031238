//! The streaming feature builder against the independent reference.

mod common;

use common::*;
use glam::DMat4;
use glam::DVec3;
use p2net_kitti::{Scan, Scores};
use p2net_temporal::{
    CorrespondenceStream, FeatureLayout, FeatureStream, Features, TemporalError,
    feature_column_names, feature_columns, paper_row,
};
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

/// Indices of `cloud` by distance to `p` (float64), lowest index on ties,
/// leaving out `exclude` (at squared distance `d_exclude`); `take` of them,
/// the last repeated (or `exclude` when none is left) where the cloud has
/// too few: the definition of a variant's further neighbours, written out
/// directly. Also, per entry, whether it is a near tie with the entry
/// before or after it (another point as close within rounding, which the
/// search may take instead).
fn brute_ranked(
    cloud: &[DVec3],
    p: DVec3,
    exclude: usize,
    d_exclude: f64,
    take: usize,
) -> (Vec<usize>, Vec<bool>) {
    let mut all: Vec<(f64, usize)> = cloud
        .iter()
        .enumerate()
        .filter(|(m, _)| *m != exclude)
        .map(|(m, c)| ((*c - p).length_squared(), m))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let near = |a: f64, b: f64| (b - a).abs() < 1e-6 * (1.0 + a);
    let real = take.min(all.len());
    let mut idx = Vec::with_capacity(take);
    let mut tie = Vec::with_capacity(take);
    for r in 0..real {
        let before = if r == 0 { d_exclude } else { all[r - 1].0 };
        let after = all.get(r + 1).map_or(f64::INFINITY, |x| x.0);
        idx.push(all[r].1);
        tie.push(near(before, all[r].0) || near(all[r].0, after));
    }
    let (pad, pad_tie) = match idx.last() {
        Some(&m) => (m, *tie.last().unwrap()),
        None => (exclude, false),
    };
    while idx.len() < take {
        idx.push(pad);
        tie.push(pad_tie);
    }
    (idx, tie)
}

fn to_d(p: &[f32; 3]) -> DVec3 {
    DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Every column of a variant layout (further neighbours per previous frame,
/// spatial neighbours) against brute force; the paper's columns, which
/// come first, against the reference of the paper's feature.
fn run_variant(frames: &[TestFrame], layout: FeatureLayout, what: &str) {
    let q = frames[0].scores.q;
    let bc = q + 5;
    let mut stream = FeatureStream::with_layout(layout).unwrap();
    let mut checked = 0usize;
    let mut tied = 0usize;
    for t in 0..frames.len() {
        let f = &frames[t];
        let got = stream.push(f.world_from_velo, &f.scan, &f.scores).unwrap();
        assert_eq!(got.cols, layout.columns(q), "{what}: columns");
        assert_eq!(got.layout, layout);
        assert_eq!(layout.column_names(q).len(), got.cols);
        // The paper's feature is the prefix of every row.
        let (want, cols, ties) = reference_features(frames, t, layout.prev);
        let prefix = Features {
            n: got.n,
            cols,
            k: layout.prev,
            q,
            layout: FeatureLayout::paper(layout.prev),
            rows: None,
            data: (0..got.n)
                .flat_map(|i| got.row(i)[..cols].to_vec())
                .collect(),
        };
        assert_features_match(&prefix, &want, cols, layout.prev, q, &ties, what);
        let cur = &frames[t];
        let cur_pts: Vec<DVec3> = cur.scan.xyz.iter().map(to_d).collect();
        let mut check_block = |row: &[f32],
                               at: usize,
                               pt: DVec3,
                               src: &TestFrame,
                               moved: &[DVec3],
                               m: usize,
                               tie: bool,
                               ctx: &str| {
            let b = &row[at..at + bc];
            let dv = moved[m] - pt;
            let d = dv.length() as f32;
            assert!(
                (b[4] - d).abs() <= 1e-5 * (1.0 + d),
                "{ctx}: d {} vs {d}",
                b[4]
            );
            checked += 1;
            if tie {
                tied += 1;
                return;
            }
            let want = [dv.x as f32, dv.y as f32, dv.z as f32, src.scan.remission[m]];
            for c in 0..4 {
                assert!(
                    (b[c] - want[c]).abs() <= 2e-6 * (1.0 + want[c].abs()),
                    "{ctx}: col {c}: {} vs {}",
                    b[c],
                    want[c]
                );
            }
            assert_eq!(&b[5..], src.scores.row(m), "{ctx}: scores");
        };
        for j in 1..=layout.prev {
            let u = t.saturating_sub(j);
            let prev = &frames[u];
            let t_from_u = cur.world_from_velo.inverse() * prev.world_from_velo;
            let moved: Vec<DVec3> = prev
                .scan
                .xyz
                .iter()
                .map(|p| t_from_u.transform_point3(to_d(p)))
                .collect();
            for (i, &pt) in cur_pts.iter().enumerate() {
                // Rank 1: the point itself at frame 0, else the nearest.
                let first = if u == t { i } else { brute_nn(&moved, pt).0 };
                let d_first = (moved[first] - pt).length_squared();
                let (idx, ties) = brute_ranked(&moved, pt, first, d_first, layout.neighbours - 1);
                for (r, (&m, &tie)) in idx.iter().zip(&ties).enumerate() {
                    let rank = r + 2;
                    let at = layout.prev_block(q, j, rank);
                    check_block(
                        got.row(i),
                        at,
                        pt,
                        prev,
                        &moved,
                        m,
                        tie,
                        &format!("{what}, frame {t}, point {i}, t-{j} rank {rank}"),
                    );
                }
            }
        }
        for i in 0..got.n {
            let pt = cur_pts[i];
            let (idx, ties) = brute_ranked(&cur_pts, pt, i, 0.0, layout.spatial);
            for (r, (&m, &tie)) in idx.iter().zip(&ties).enumerate() {
                let at = layout.spatial_block(q, r + 1);
                check_block(
                    got.row(i),
                    at,
                    pt,
                    cur,
                    &cur_pts,
                    m,
                    tie,
                    &format!("{what}, frame {t}, point {i}, spatial {}", r + 1),
                );
            }
        }
    }
    println!(
        "{what}, {layout:?}: {checked} further neighbour blocks checked ({tied} near ties: distance only)"
    );
    assert!(checked > 0);
}

#[test]
fn variant_columns_match_brute_force() {
    for (seed, layout) in [
        (
            200,
            FeatureLayout {
                prev: 2,
                neighbours: 3,
                spatial: 0,
            },
        ),
        (
            201,
            FeatureLayout {
                prev: 1,
                neighbours: 1,
                spatial: 4,
            },
        ),
        (
            202,
            FeatureLayout {
                prev: 3,
                neighbours: 2,
                spatial: 3,
            },
        ),
    ] {
        let f = frames(seed, 4, 4, |i| 500 + 31 * i);
        run_variant(&f, layout, "random frames");
    }
}

#[test]
fn variant_with_fewer_points_than_neighbours() {
    // Frame 0 has 2 points and frame 1 has 3: fewer than the 4 further
    // neighbours asked for, so the last one found repeats.
    let f = frames(210, 4, 3, |i| [2, 3, 300, 300][i]);
    run_variant(
        &f,
        FeatureLayout {
            prev: 2,
            neighbours: 5,
            spatial: 4,
        },
        "tiny frames",
    );
}

/// Features of some rows only (the points a skip rule leaves to the
/// network): the variant neighbours searched for those rows give exactly
/// those rows of the whole matrix, and `paper_row` is the paper's prefix
/// of every row. Frame 0 included (its own previous frame).
#[test]
fn rows_subset_is_those_rows_of_the_whole_matrix() {
    let seed = 220;
    println!("seed {seed}");
    let f = frames(seed, 4, 4, |i| 700 + 17 * i);
    let layout = FeatureLayout {
        prev: 2,
        neighbours: 2,
        spatial: 3,
    };
    let q = 4;
    let paper_cols = FeatureLayout::paper(2).columns(q);
    let mut whole = CorrespondenceStream::with_layout(layout).unwrap();
    let mut part = CorrespondenceStream::with_layout(layout).unwrap();
    let mut r = rng(seed);
    for (t, fr) in f.iter().enumerate() {
        let all = whole
            .push("t", fr.world_from_velo, fr.scan.clone(), fr.scores.clone())
            .unwrap()
            .features();
        let mut step = part
            .push_nearest("t", fr.world_from_velo, fr.scan.clone(), fr.scores.clone())
            .unwrap();
        let mut row = vec![f32::NAN; paper_cols];
        for i in 0..fr.scan.len() {
            paper_row(&step.current, &step.correspondences, i, &mut row);
            assert_eq!(row[..], all.row(i)[..paper_cols], "frame {t} point {i}");
        }
        let rows: Vec<u32> = (0..fr.scan.len() as u32)
            .filter(|_| r.random_bool(0.4))
            .collect();
        step.search_variants(Some(rows.clone().into()));
        let some = step.features();
        assert_eq!((some.n, some.cols), (rows.len(), all.cols));
        assert_eq!(some.rows.as_deref(), Some(&rows[..]));
        for (k, &i) in rows.iter().enumerate() {
            assert_eq!(some.row(k), all.row(i as usize), "frame {t} point {i}");
        }
    }
}

#[test]
fn k5_matches_reference() {
    let f = frames(105, 7, 5, |i| 900 + 13 * i);
    run(&f, 5, "random frames");
}

#[test]
fn variant_column_names_and_offsets() {
    let l = FeatureLayout {
        prev: 2,
        neighbours: 3,
        spatial: 2,
    };
    let q = 3;
    let names = l.column_names(q);
    assert_eq!(names.len(), (2 * 3 + 2) * 8 + 4);
    assert_eq!(names.len(), l.columns(q));
    // The paper's columns first, unchanged.
    assert_eq!(
        &names[..feature_columns(q, 2)],
        &feature_column_names(q, 2)[..]
    );
    assert_eq!(names[l.prev_block(q, 1, 2)], "u1.n2.dx");
    assert_eq!(names[l.prev_block(q, 1, 3) + 4], "u1.n3.d");
    assert_eq!(names[l.prev_block(q, 2, 2) + 5], "u2.n2.c0");
    assert_eq!(names[l.prev_block(q, 2, 1)], "u2.dx");
    assert_eq!(names[l.spatial_block(q, 1)], "s1.dx");
    assert_eq!(names[l.spatial_block(q, 2) + 3], "s2.r_nn");
    assert_eq!(names.last().unwrap(), "s2.c2");
    // Every score group, found by name: the c0 of each block and the own c0.
    let c0: Vec<usize> = (0..names.len())
        .filter(|&i| names[i] == "c0" || names[i].ends_with(".c0"))
        .collect();
    assert_eq!(l.score_columns(q), c0);
    assert_eq!(c0.len(), 2 * 3 + 2 + 1);
    assert!(
        FeatureLayout {
            prev: 2,
            neighbours: 0,
            spatial: 0
        }
        .validate()
        .is_err()
    );
    assert!(
        FeatureLayout {
            prev: 2,
            neighbours: 1,
            spatial: 33
        }
        .validate()
        .is_err()
    );
    assert!(FeatureLayout::paper(0).validate().is_err());
    assert!(
        FeatureStream::with_layout(FeatureLayout {
            prev: 1,
            neighbours: 17,
            spatial: 0
        })
        .is_err()
    );
}
