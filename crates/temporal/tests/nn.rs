//! The kd-tree against exhaustive search.

mod common;

use common::*;
use glam::DVec3;
use p2net_temporal::{FrameTree, TemporalError, brute_force_nearest};
use rand::Rng;

/// Checks every query: the tree's neighbour is at the smallest distance
/// (float64 on the original coordinates, up to float32 rounding of the
/// rotated tree coordinates), and its reported distance is right.
fn check(points: &[[f32; 3]], queries: &[[f32; 3]], what: &str) {
    let tree = FrameTree::build(points, what).unwrap();
    let got = tree.nearest_all(queries);
    let want = brute_force_nearest(points, queries);
    let cloud: Vec<DVec3> = points
        .iter()
        .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    let mut same_index = 0;
    for (i, q) in queries.iter().enumerate() {
        let qd = DVec3::new(q[0] as f64, q[1] as f64, q[2] as f64);
        let m = got.index[i] as usize;
        let d_got = (cloud[m] - qd).length_squared();
        let d_best = want.dist2[i] as f64;
        let scale = 1.0 + qd.length_squared();
        assert!(
            d_got <= d_best + 1e-5 * scale,
            "{what}: query {i} {q:?}: tree gives point {m} at d^2 {d_got}, brute force point {} at {d_best}",
            want.index[i]
        );
        assert!(
            (got.dist2[i] as f64 - d_got).abs() <= 1e-5 * scale,
            "{what}: query {i}: reported d^2 {} but it is {d_got}",
            got.dist2[i]
        );
        same_index += (m == want.index[i] as usize) as usize;
    }
    println!(
        "{what}: {} queries, {same_index} with the same index as brute force",
        queries.len()
    );
}

#[test]
fn random_clouds() {
    for seed in [1u64, 2, 3] {
        let mut r = rng(seed);
        let n = r.random_range(1..3000);
        let pts = random_cloud(&mut r, n);
        let qs = random_cloud(&mut r, 2000);
        check(&pts, &qs, &format!("random cloud, seed {seed}, {n} points"));
        // Queries on the points themselves: distance 0.
        check(&pts, &pts, &format!("self queries, seed {seed}"));
    }
}

#[test]
fn many_duplicates() {
    let mut r = rng(10);
    let base = random_cloud(&mut r, 50);
    // 5000 points from 50 distinct positions, and one position 2000 times.
    let mut pts: Vec<[f32; 3]> = (0..5000).map(|_| base[r.random_range(0..50)]).collect();
    pts.extend(std::iter::repeat_n(base[7], 2000));
    let qs = random_cloud(&mut r, 1000);
    check(&pts, &qs, "duplicates");
    check(&pts, &base, "duplicates, queried on themselves");
    // All points identical.
    let same = vec![[1.5f32, -2.0, 0.25]; 4000];
    check(&same, &qs, "all points identical");
}

#[test]
fn collinear_scan_lines() {
    let mut r = rng(11);
    // Rings on the ground plane (a spinning sensor's lines), evenly spaced
    // along x-lines, and points on a single axis-aligned line.
    let mut pts = Vec::new();
    for ring in 0..16 {
        let radius = 3.0 + ring as f32 * 1.5;
        for a in 0..1024 {
            let phi = a as f32 / 1024.0 * std::f32::consts::TAU;
            pts.push([radius * phi.cos(), radius * phi.sin(), -1.73]);
        }
    }
    for i in 0..3000 {
        pts.push([i as f32 * 0.01, 5.0, 0.0]);
    }
    let qs: Vec<[f32; 3]> = (0..3000)
        .map(|_| {
            [
                r.random_range(-30.0..30.0),
                r.random_range(-30.0..30.0),
                r.random_range(-2.0..1.0),
            ]
        })
        .collect();
    check(&pts, &qs, "rings and a line");
    let line: Vec<[f32; 3]> = (0..5000).map(|i| [0.0, 0.0, i as f32 * 0.02]).collect();
    check(&line, &qs, "one vertical line");
}

#[test]
fn a_frame_with_one_point() {
    let mut r = rng(12);
    let qs = random_cloud(&mut r, 500);
    check(&[[3.0, 4.0, 5.0]], &qs, "one point");
    let tree = FrameTree::build(&[[3.0, 4.0, 5.0]], "one point").unwrap();
    assert!(tree.nearest_all(&qs).index.iter().all(|&i| i == 0));
}

#[test]
fn an_empty_frame_is_an_error() {
    let e = FrameTree::build(&[], "sequence 04 frame 7").unwrap_err();
    assert!(matches!(e, TemporalError::EmptyFrame { .. }));
    assert!(e.to_string().contains("sequence 04 frame 7"), "{e}");
}
