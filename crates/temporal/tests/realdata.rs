//! Alignment on real KITTI scans (../shared/realdata, read in place): the
//! poses must bring scan 1 of sequence 00 onto scan 0. Static upright things
//! (building, fence, trunk, pole, traffic-sign) are where a wrong pose shows
//! most: the ground looks the same after a small shift along it, a wall does
//! not.

use p2net_kitti::{Dataset, LabelConfig};
use p2net_temporal::{FrameTree, brute_force_nearest, transform_points};

const UPRIGHT: [&str; 5] = ["building", "fence", "trunk", "pole", "traffic-sign"];

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

#[test]
fn real_scans_align_with_their_poses() {
    let Some(root) = p2net_testkit::mini_kitti("real_scans_align_with_their_poses") else {
        return;
    };
    let seq = Dataset::open(&root).unwrap().sequence("00").unwrap();
    let poses = seq.poses().unwrap();
    let config = LabelConfig::semantic_kitti();
    let lut = config.raw_to_train();
    let upright: Vec<u32> = (0..config.num_classes())
        .filter(|&c| UPRIGHT.contains(&config.class_name(c).as_str()))
        .map(|c| c as u32)
        .collect();
    assert_eq!(upright.len(), UPRIGHT.len());

    let scan0 = seq.read_scan(0).unwrap();
    let scan1 = seq.read_scan(1).unwrap();
    let labels1 = seq.read_labels(1, scan1.len()).unwrap();
    // Upright static points of scan 1 at 3-40 m from its sensor: nearer
    // is mostly the car itself and its shadow, farther too sparse to have
    // a close neighbour in the other scan.
    let picked: Vec<[f32; 3]> = scan1
        .xyz
        .iter()
        .zip(&labels1)
        .filter(|(p, l)| {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            (3.0..=40.0).contains(&r) && lut.get(*l & 0xFFFF).is_some_and(|t| upright.contains(&t))
        })
        .map(|(p, _)| *p)
        .collect();
    assert!(picked.len() > 5000, "{} upright points", picked.len());

    let tree = FrameTree::build(&scan0.xyz, "scan 0").unwrap();
    let velo0_from_velo1 = poses.velo_t_from_velo_u(0, 1);
    let aligned = transform_points(velo0_from_velo1, &picked);
    let dist = |queries: &[[f32; 3]]| {
        median(
            tree.nearest_all(queries)
                .dist2
                .iter()
                .map(|d| d.sqrt())
                .collect(),
        )
    };
    let (with_poses, identity) = (dist(&aligned), dist(&picked));
    println!(
        "{} upright points of scan 1; median nearest-neighbour distance in scan 0: \
         {:.1} cm aligned with the poses, {:.1} cm with identity poses",
        picked.len(),
        100.0 * with_poses,
        100.0 * identity
    );
    // Measured here: 4.0 cm and 11.6 cm. The aligned side is bounded by the beam
    // spacing (a scan does not hit the same spot twice), the identity side
    // by the car's motion between two scans at 10 Hz.
    assert!(
        (0.02..0.05).contains(&with_poses),
        "aligned: {with_poses} m"
    );
    assert!(
        (0.08..0.16).contains(&identity),
        "identity poses: {identity} m"
    );
    assert!(identity > 2.0 * with_poses);

    // The distances come from the exact search: brute force agrees on a
    // sample of the queries.
    let sample: Vec<[f32; 3]> = aligned.iter().step_by(97).copied().collect();
    let exact = brute_force_nearest(&scan0.xyz, &sample);
    let fast = tree.nearest_all(&sample);
    for (a, b) in exact.dist2.iter().zip(&fast.dist2) {
        assert!((a - b).abs() <= 1e-6 * a.max(1.0), "{a} vs {b}");
    }
}
