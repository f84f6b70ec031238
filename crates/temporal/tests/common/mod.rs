//! Test helpers: random frames and an independent, straightforward
//! implementation of the P²Net feature (brute-force nearest neighbours in
//! frame t coordinates, the formula of DESIGN.md written out directly).
#![allow(dead_code)]

use glam::{DMat4, DVec3};
use p2net_kitti::{Scan, Scores};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    println!("seed {seed}");
    ChaCha8Rng::seed_from_u64(seed)
}

/// Points uniform in a box, plus a noisy ground plane and a few scan-line
/// like straight rows (collinear, evenly spaced).
pub fn random_cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
    let mut pts = Vec::with_capacity(n);
    for i in 0..n {
        let p = match i % 3 {
            0 => [
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                rng.random_range(-2.0..4.0),
            ],
            1 => [
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                -1.73 + rng.random_range(-0.02..0.02),
            ],
            _ => {
                let row = rng.random_range(0..8) as f32;
                let t = rng.random_range(-15.0f32..15.0);
                [t, 2.0 * row - 8.0, 0.5 * row - 1.0]
            }
        };
        pts.push(p);
    }
    pts
}

pub fn random_scan(rng: &mut ChaCha8Rng, n: usize) -> Scan {
    let xyz = random_cloud(rng, n);
    let remission = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
    Scan { xyz, remission }
}

pub fn random_scores(rng: &mut ChaCha8Rng, n: usize, q: usize) -> Scores {
    let mut data = Vec::with_capacity(n * q);
    for _ in 0..n {
        let row: Vec<f32> = (0..q).map(|_| rng.random_range(0.01f32..1.0)).collect();
        let s: f32 = row.iter().sum();
        data.extend(row.iter().map(|v| v / s));
    }
    Scores::new(n, q, data)
}

/// A pose that drives and turns a little from frame to frame.
pub fn random_pose(rng: &mut ChaCha8Rng, i: usize) -> DMat4 {
    let t = i as f64;
    DMat4::from_translation(DVec3::new(
        1.2 * t + rng.random_range(-0.1..0.1),
        0.3 * t + rng.random_range(-0.1..0.1),
        rng.random_range(-0.05..0.05),
    )) * DMat4::from_euler(
        glam::EulerRot::ZYX,
        0.05 * t + rng.random_range(-0.02..0.02),
        rng.random_range(-0.01..0.01),
        rng.random_range(-0.01..0.01),
    )
}

pub struct TestFrame {
    pub world_from_velo: DMat4,
    pub scan: Scan,
    pub scores: Scores,
}

/// Reference nearest neighbour of `p` among `cloud`, float64, lowest index
/// on ties: (index, distance^2).
pub fn brute_nn(cloud: &[DVec3], p: DVec3) -> (usize, f64) {
    let mut best = (0, f64::INFINITY);
    for (m, c) in cloud.iter().enumerate() {
        let d = (*c - p).length_squared();
        if d < best.1 {
            best = (m, d);
        }
    }
    best
}

/// The feature matrix of frame `t`, written out from the definition:
/// previous frames moved into frame t with T_t^-1 T_u, missing frames
/// replaced by frame 0, exhaustive nearest neighbour search.
/// Also returns, per slot, whether each point's neighbour was a near tie.
pub fn reference_features(
    frames: &[TestFrame],
    t: usize,
    k: usize,
) -> (Vec<f32>, usize, Vec<Vec<bool>>) {
    let cur = &frames[t];
    let q = cur.scores.q;
    let cols = k * (q + 5) + q + 1;
    let n = cur.scan.xyz.len();
    let mut out = vec![f32::NAN; n * cols];
    let mut ties = Vec::new();
    for j in 1..=k {
        let u = t.saturating_sub(j);
        let prev = &frames[u];
        let t_from_u = cur.world_from_velo.inverse() * prev.world_from_velo;
        let moved: Vec<DVec3> = prev
            .scan
            .xyz
            .iter()
            .map(|p| t_from_u.transform_point3(DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)))
            .collect();
        let mut tie = vec![false; n];
        for i in 0..n {
            let p = cur.scan.xyz[i];
            let pt = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let (m, d2) = brute_nn(&moved, pt);
            // A near tie that matters: another point about as close whose
            // position, remission or scores differ (exact duplicates with
            // the same data give the same feature whichever is taken).
            let eps = 1e-6 * (1.0 + d2);
            tie[i] = moved.iter().enumerate().any(|(o, c)| {
                o != m
                    && (*c - pt).length_squared() - d2 < eps
                    && (prev.scan.xyz[o] != prev.scan.xyz[m]
                        || prev.scan.remission[o] != prev.scan.remission[m]
                        || prev.scores.row(o) != prev.scores.row(m))
            });
            let row = &mut out[i * cols..(i + 1) * cols];
            let o = (j - 1) * (q + 5);
            let dv = moved[m] - pt;
            row[o] = dv.x as f32;
            row[o + 1] = dv.y as f32;
            row[o + 2] = dv.z as f32;
            row[o + 3] = prev.scan.remission[m];
            row[o + 4] = (dv.x * dv.x + dv.y * dv.y + dv.z * dv.z).sqrt() as f32;
            for c in 0..q {
                row[o + 5 + c] = prev.scores.data[m * q + c];
            }
        }
        ties.push(tie);
    }
    for i in 0..n {
        let row = &mut out[i * cols..(i + 1) * cols];
        let o = k * (q + 5);
        row[o] = cur.scan.remission[i];
        for c in 0..q {
            row[o + 1 + c] = cur.scores.data[i * q + c];
        }
    }
    (out, cols, ties)
}

/// Compares a feature matrix with the reference; rows whose neighbour is a
/// near tie (another point as close within rounding) may legitimately
/// differ in the neighbour's remission and scores, so for those only the
/// distance is checked. Returns the number of such rows.
pub fn assert_features_match(
    got: &p2net_temporal::Features,
    want: &[f32],
    cols: usize,
    k: usize,
    q: usize,
    ties: &[Vec<bool>],
    what: &str,
) -> usize {
    assert_eq!(got.cols, cols, "{what}: columns");
    assert_eq!(got.data.len(), want.len(), "{what}: size");
    let n = want.len() / cols;
    let mut tied = 0;
    for i in 0..n {
        let g = &got.data[i * cols..(i + 1) * cols];
        let w = &want[i * cols..(i + 1) * cols];
        for c in 0..cols {
            let slot = c / (q + 5);
            let in_slot = c % (q + 5);
            if slot < k && ties[slot][i] {
                if in_slot == 4 {
                    assert!(
                        (g[c] - w[c]).abs() <= 1e-5 * (1.0 + w[c].abs()),
                        "{what}: row {i} col {c}: d {} vs {}",
                        g[c],
                        w[c]
                    );
                }
                continue;
            }
            let tol = 2e-6 * (1.0 + w[c].abs());
            assert!(
                (g[c] - w[c]).abs() <= tol,
                "{what}: row {i} col {c}: got {} want {}",
                g[c],
                w[c]
            );
        }
        if (0..k).any(|s| ties[s][i]) {
            tied += 1;
        }
    }
    tied
}
