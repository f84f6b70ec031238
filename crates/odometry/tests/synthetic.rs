//! The odometry on simulated scans whose poses are known exactly: a
//! street (ground, two façades with recesses, poles, parked boxes), each
//! scan a fresh random sample of the surfaces within the sensor's range
//! (so no two scans share a point), with range noise. And the bad inputs:
//! too few points, non-finite coordinates, identical scans, a jump, a flat
//! plane only.

use glam::{DAffine3, DMat4, DQuat, DVec3};
use p2net_odometry::{FrameFlag, Odometry, OdometryConfig, relative_errors};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SEED: u64 = 20_261_225;

/// A surface patch of the street: `origin + u a + v b`, `u, v` in [0, 1].
struct Patch {
    origin: DVec3,
    a: DVec3,
    b: DVec3,
}

fn patch(origin: [f64; 3], a: [f64; 3], b: [f64; 3]) -> Patch {
    Patch {
        origin: origin.into(),
        a: a.into(),
        b: b.into(),
    }
}

/// A 400 m street along x: ground, façades at y = +-9 m with a recess
/// every 12 m, a pole every 15 m, a box every 20 m.
fn street() -> Vec<Patch> {
    let mut out = vec![patch(
        [-50.0, -9.0, -1.8],
        [450.0, 0.0, 0.0],
        [0.0, 18.0, 0.0],
    )];
    let mut x = -50.0;
    while x < 400.0 {
        for side in [-1.0f64, 1.0] {
            let y = 9.0 * side;
            // Façade 8 m of each 12, a recess 3 m deep in the other 4
            // (its side walls face along the street).
            out.push(patch([x, y, -1.8], [8.0, 0.0, 0.0], [0.0, 0.0, 10.0]));
            out.push(patch(
                [x + 8.0, y + 3.0 * side, -1.8],
                [4.0, 0.0, 0.0],
                [0.0, 0.0, 10.0],
            ));
            out.push(patch(
                [x + 8.0, y, -1.8],
                [0.0, 3.0 * side, 0.0],
                [0.0, 0.0, 10.0],
            ));
            out.push(patch(
                [x + 12.0, y, -1.8],
                [0.0, 3.0 * side, 0.0],
                [0.0, 0.0, 10.0],
            ));
        }
        x += 12.0;
    }
    let mut x = -45.0;
    while x < 400.0 {
        // A square pole 0.3 m wide, 4 m high, at y = 6.
        for (o, a) in [
            ([x, 6.0, -1.8], [0.3, 0.0, 0.0]),
            ([x, 6.0, -1.8], [0.0, 0.3, 0.0]),
            ([x + 0.3, 6.0, -1.8], [0.0, 0.3, 0.0]),
            ([x, 6.3, -1.8], [0.3, 0.0, 0.0]),
        ] {
            out.push(patch(o, a, [0.0, 0.0, 4.0]));
        }
        x += 15.0;
    }
    let mut x = -40.0;
    while x < 400.0 {
        // A parked car-sized box at y = -5.
        out.push(patch([x, -6.0, -1.8], [4.0, 0.0, 0.0], [0.0, 0.0, 1.5]));
        out.push(patch([x, -4.2, -1.8], [4.0, 0.0, 0.0], [0.0, 0.0, 1.5]));
        out.push(patch([x, -6.0, -1.8], [0.0, 1.8, 0.0], [0.0, 0.0, 1.5]));
        out.push(patch(
            [x + 4.0, -6.0, -1.8],
            [0.0, 1.8, 0.0],
            [0.0, 0.0, 1.5],
        ));
        out.push(patch([x, -6.0, -0.3], [4.0, 0.0, 0.0], [0.0, 1.8, 0.0]));
        x += 20.0;
    }
    out
}

/// A scan at `world_from_sensor`: `n` points drawn on the patches within
/// `range` of the sensor, in proportion to their area, with 1 cm noise
/// along the ray; sensor coordinates.
fn scan(
    patches: &[Patch],
    world_from_sensor: &DAffine3,
    n: usize,
    range: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<[f32; 3]> {
    let sensor = world_from_sensor.translation;
    let near: Vec<&Patch> = patches
        .iter()
        .filter(|p| {
            let c = p.origin + 0.5 * (p.a + p.b);
            c.distance(sensor) < range + 0.5 * (p.a.length() + p.b.length())
        })
        .collect();
    let areas: Vec<f64> = near.iter().map(|p| p.a.cross(p.b).length()).collect();
    let total: f64 = areas.iter().sum();
    let inv = world_from_sensor.inverse();
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let mut pick = rng.random_range(0.0..total);
        let mut i = 0;
        while pick > areas[i] && i + 1 < areas.len() {
            pick -= areas[i];
            i += 1;
        }
        let p = near[i];
        let w = p.origin + p.a * rng.random_range(0.0..1.0) + p.b * rng.random_range(0.0..1.0);
        let local = inv.transform_point3(w);
        let r = local.length();
        if r < 2.0 || r > range {
            continue;
        }
        let noisy = local * (1.0 + rng.random_range(-0.01..0.01) / r);
        out.push([noisy.x as f32, noisy.y as f32, noisy.z as f32]);
    }
    out
}

/// Poses along the street: 1 m per scan with a gentle weave (yaw and
/// lateral sway) and a little pitch.
fn true_pose(i: usize) -> DAffine3 {
    let t = i as f64;
    let yaw = 0.05 * (t / 15.0).sin();
    let pitch = 0.01 * (t / 7.0).sin();
    DAffine3::from_rotation_translation(
        DQuat::from_rotation_z(yaw) * DQuat::from_rotation_y(pitch),
        DVec3::new(t, 1.5 * (t / 20.0).sin(), 0.05 * (t / 9.0).sin()),
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn simulated_street_100_frames_accurate_with_little_drift() {
    println!("seed {SEED}");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let patches = street();
    let mut odometry = Odometry::new(OdometryConfig::default()).unwrap();
    let frames = 100;
    let mut truth = Vec::new();
    let mut est = Vec::new();
    for i in 0..frames {
        let pose = true_pose(i);
        let xyz = scan(&patches, &pose, 60_000, 60.0, &mut rng);
        let e = odometry
            .register(&xyz, None, &format!("frame {i}"))
            .unwrap();
        assert!(e.flags.is_empty(), "frame {i}: {:?}", e.flags);
        // Relative to the first scan, as the odometry's world is.
        truth.push(DMat4::from(true_pose(0).inverse() * pose));
        est.push(e.world_from_sensor);
    }
    let errors = relative_errors(&est, &truth);
    let med = median(errors.iter().map(|e| e.translation).collect());
    let path: f64 = (1..frames)
        .map(|i| {
            truth[i]
                .w_axis
                .truncate()
                .distance(truth[i - 1].w_axis.truncate())
        })
        .sum();
    let drift = est[frames - 1]
        .w_axis
        .truncate()
        .distance(truth[frames - 1].w_axis.truncate());
    println!(
        "simulated street: median per-frame error {:.2} cm, end drift {:.3} m over {path:.1} m ({:.3} %)",
        100.0 * med,
        drift,
        100.0 * drift / path
    );
    assert!(med <= 0.01, "median per-frame translation error {med} m");
    assert!(drift <= 0.01 * path, "drift {drift} m over {path} m");
}

#[test]
fn a_flat_plane_only_is_flagged_degenerate() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 1);
    let plane = vec![patch(
        [-100.0, -100.0, -1.8],
        [200.0, 0.0, 0.0],
        [0.0, 200.0, 0.0],
    )];
    let mut odometry = Odometry::new(OdometryConfig::default()).unwrap();
    let mut flagged = 0;
    for i in 0..5 {
        let pose = DAffine3::from_translation(DVec3::new(i as f64, 0.0, 0.0));
        let xyz = scan(&plane, &pose, 20_000, 40.0, &mut rng);
        let e = odometry.register(&xyz, None, "plane").unwrap();
        println!(
            "frame {i}: observability {:.4}, flags {:?}",
            e.observability, e.flags
        );
        if i > 0 {
            assert!(
                e.flags
                    .iter()
                    .any(|f| matches!(f, FrameFlag::Degenerate { .. })),
                "frame {i}: a plane constrains no horizontal motion: {:?}",
                e.flags
            );
            flagged += 1;
        }
    }
    assert_eq!(flagged, 4);
}

#[test]
fn bad_inputs_are_flagged_by_frame_never_absurd() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 2);
    let patches = street();
    let mut odometry = Odometry::new(OdometryConfig::default()).unwrap();
    let a = scan(&patches, &true_pose(0), 20_000, 60.0, &mut rng);
    odometry.register(&a, None, "frame 0").unwrap();

    // The same scan again: zero motion is a valid answer.
    let e = odometry.register(&a, None, "frame 1").unwrap();
    assert!(e.flags.is_empty(), "{:?}", e.flags);
    let moved = e.world_from_sensor.w_axis.truncate().length();
    assert!(moved < 1e-3, "identical scans moved {moved} m");

    // NaN and inf coordinates are dropped and counted.
    let mut b = scan(&patches, &true_pose(1), 20_000, 60.0, &mut rng);
    b[10] = [f32::NAN, 0.0, 0.0];
    b[20] = [0.0, f32::INFINITY, 0.0];
    b[30] = [0.0, 0.0, f32::NEG_INFINITY];
    let e = odometry.register(&b, None, "frame 2").unwrap();
    assert_eq!(e.dropped_non_finite, 3);
    assert!(e.flags.is_empty(), "{:?}", e.flags);

    // Fewer than 100 points: flagged, the prediction kept.
    let few = &b[100..150];
    let e = odometry.register(few, None, "frame 3").unwrap();
    assert!(
        matches!(e.flags[..], [FrameFlag::TooFewPoints { points: 50 }]),
        "{:?}",
        e.flags
    );
    assert!(e.fell_back());
    let msg = e.flags[0].to_string();
    assert!(msg.contains("50"), "{msg}");

    // A jump of 40 m sideways and a half turn (a teleport, a swapped
    // scan): ICP cannot follow; the frame is flagged, the pose falls back
    // to the prediction (finite, near the last one).
    let jump = DAffine3::from_rotation_translation(
        DQuat::from_rotation_z(3.0),
        DVec3::new(150.0, 40.0, 3.0),
    );
    let far = scan(&patches, &jump, 20_000, 60.0, &mut rng);
    let before = odometry.pose();
    let e = odometry.register(&far, None, "frame 4").unwrap();
    println!(
        "jump: flags {:?}, inliers {}/{}",
        e.flags, e.inliers, e.source_points
    );
    assert!(
        e.flags
            .iter()
            .any(|f| matches!(f, FrameFlag::Diverged { .. })),
        "{:?}",
        e.flags
    );
    assert!(e.fell_back());
    let step = (before.w_axis.truncate() - e.world_from_sensor.w_axis.truncate()).length();
    assert!(
        e.world_from_sensor.is_finite() && step < 5.0,
        "fell back {step} m from the last pose"
    );

    // Per-point times of the wrong length: a clear error naming the scan.
    let err = odometry
        .register(&a, Some(&[0.0; 3]), "frame 5")
        .unwrap_err()
        .to_string();
    assert!(err.contains("frame 5"), "{err}");
}
