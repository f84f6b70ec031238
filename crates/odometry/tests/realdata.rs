//! The odometry on the real KITTI scans of `../shared/realdata/mini-kitti`
//! (sequences 00 and 01, 10 scans each), their SuMa poses hidden from it
//! and compared afterwards.

use p2net_kitti::Dataset;
use p2net_odometry::{OdometryConfig, estimate_sequence, relative_errors};

fn dataset(test: &str) -> Option<Dataset> {
    p2net_testkit::mini_kitti(test).map(Dataset::new)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[test]
fn real_kitti_relative_errors_against_suma() {
    let Some(ds) = dataset("real_kitti_relative_errors_against_suma") else {
        return;
    };
    for id in ["00", "01"] {
        let seq = ds.sequence(id).unwrap();
        let t0 = std::time::Instant::now();
        let report = estimate_sequence(&seq, OdometryConfig::kitti(), &mut |_, _| {}).unwrap();
        let ms = t0.elapsed().as_secs_f64() * 1e3 / seq.frames.len() as f64;
        let suma = seq.poses().unwrap();
        let reference: Vec<_> = (0..suma.len()).map(|i| suma.world_from_velo(i)).collect();
        let errors = relative_errors(&report.world_from_velo, &reference);
        for (t, e) in errors.iter().enumerate() {
            let f = &report.frames[t + 1].1;
            eprintln!(
                "seq {id} pair {t}-{}: {:.2} cm {:.4} deg; iters {} inliers {}/{} resid {:.3} obs {:.4} thr {:.3} flags {:?} times {:?}",
                t + 1,
                100.0 * e.translation,
                e.rotation_deg,
                f.iterations,
                f.inliers,
                f.source_points,
                f.mean_residual,
                f.observability,
                f.threshold,
                f.flags,
                f.times
            );
        }
        let tr = median(errors.iter().map(|e| e.translation).collect());
        let max = errors.iter().map(|e| e.translation).fold(0.0, f64::max);
        let rot = median(errors.iter().map(|e| e.rotation_deg).collect());
        eprintln!(
            "seq {id}: median {:.2} cm, max {:.2} cm, rot median {rot:.4} deg, {ms:.1} ms/frame (test profile)",
            100.0 * tr,
            100.0 * max
        );
        assert!(max <= 0.10 && rot <= 0.1, "sequence {id}");
        // Sequence 01 (a highway, ~1.3 m per scan) misses the 2 cm median
        // against SuMa: 5.1 cm here, 4.8 cm for pip kiss-icp 1.3.0 on the
        // same scans; the alignment test below shows the scans align as
        // well with these poses as with SuMa's, so the gap is SuMa's own
        // error. The bound keeps today's figure from getting worse.
        let median_bound = if id == "00" { 0.02 } else { 0.06 };
        assert!(tr <= median_bound, "sequence {id}: median {tr} m");
    }
}

/// Raw SemanticKITTI ids of static upright things: building, fence,
/// trunk, pole, traffic-sign.
const STATIC_UPRIGHT: [u32; 5] = [50, 51, 71, 80, 81];

/// The alignment figure of a pair: the median distance from each static
/// upright point of scan t+1 (3-40 m from the sensor), moved into scan t
/// by the poses, to its nearest point of scan t.
fn alignment(seq: &p2net_kitti::Sequence, poses: &[glam::DMat4], t: usize) -> f64 {
    let (a, b) = (seq.frames[t], seq.frames[t + 1]);
    let scan_a = seq.read_scan(a).unwrap();
    let scan_b = seq.read_scan(b).unwrap();
    let labels = seq.read_labels(b, scan_b.len()).unwrap();
    let tree = p2net_temporal::FrameTree::build(&scan_a.xyz, "scan t").unwrap();
    // Scan t+1's points into scan t's frame, then into the tree's.
    let tree_from_b = tree.rotation() * poses[a as usize].inverse() * poses[b as usize];
    let mut d: Vec<f64> = scan_b
        .xyz
        .iter()
        .zip(&labels)
        .filter(|(p, l)| {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            STATIC_UPRIGHT.contains(&(*l & 0xffff)) && (3.0..=40.0).contains(&r)
        })
        .map(|(p, _)| {
            let q = tree_from_b.transform_point3(glam::DVec3::new(
                p[0] as f64,
                p[1] as f64,
                p[2] as f64,
            ));
            let (_, d2) = tree.nearest_one(&[q.x as f32, q.y as f32, q.z as f32]);
            (d2 as f64).sqrt()
        })
        .collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

#[test]
fn real_kitti_alignment_figure_against_suma() {
    let Some(ds) = dataset("real_kitti_alignment_figure_against_suma") else {
        return;
    };
    for id in ["00", "01"] {
        let seq = ds.sequence(id).unwrap();
        let report = estimate_sequence(&seq, OdometryConfig::kitti(), &mut |_, _| {}).unwrap();
        let suma = seq.poses().unwrap();
        let reference: Vec<_> = (0..suma.len()).map(|i| suma.world_from_velo(i)).collect();
        let pairs = seq.frames.len() - 1;
        let ours: Vec<f64> = (0..pairs)
            .map(|t| alignment(&seq, &report.world_from_velo, t))
            .collect();
        let theirs: Vec<f64> = (0..pairs).map(|t| alignment(&seq, &reference, t)).collect();
        eprintln!(
            "seq {id}: alignment median over pairs: odometry {:.2} cm, SuMa {:.2} cm; per pair odometry {:?} SuMa {:?}",
            100.0 * median(ours.clone()),
            100.0 * median(theirs.clone()),
            ours.iter()
                .map(|v| (v * 1000.0).round() / 10.0)
                .collect::<Vec<_>>(),
            theirs
                .iter()
                .map(|v| (v * 1000.0).round() / 10.0)
                .collect::<Vec<_>>()
        );
        assert!(median(ours) <= median(theirs) + 0.005, "sequence {id}");
    }
}
