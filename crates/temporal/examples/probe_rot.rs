//! Rotation choices for the tree coordinates, on a real sequence:
//! `probe_rot DATASET SEQ T` (frame T queried in T-1 and T-2, one thread).
use glam::{DMat4, DQuat, DVec3};
use kiddo::SquaredEuclidean;
use kiddo::kd_tree::KdTree;
use kiddo::leaf_strategies::VecOfArenas;
use kiddo::stem_strategies::Eytzinger;
use p2net_kitti::Dataset;
use p2net_temporal::transform_points;

type T16 = KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 16>, 3, 16>;

fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(&a[1]).unwrap();
    let seq = ds.sequence(&a[2]).unwrap();
    let t: u32 = a[3].parse().unwrap();
    let poses = seq.poses().unwrap();
    let cur = seq.read_scan(t).unwrap();
    let rots: Vec<(&str, DMat4)> = vec![
        ("none", DMat4::IDENTITY),
        (
            "rot111",
            DMat4::from_quat(DQuat::from_rotation_arc(DVec3::Z, DVec3::ONE.normalize())),
        ),
        (
            "rot111+20deg",
            DMat4::from_quat(
                DQuat::from_axis_angle(DVec3::ONE.normalize(), 20f64.to_radians())
                    * DQuat::from_rotation_arc(DVec3::Z, DVec3::ONE.normalize()),
            ),
        ),
        (
            "rot111+40deg",
            DMat4::from_quat(
                DQuat::from_axis_angle(DVec3::ONE.normalize(), 40f64.to_radians())
                    * DQuat::from_rotation_arc(DVec3::Z, DVec3::ONE.normalize()),
            ),
        ),
        (
            "euler .6 .7 .8",
            DMat4::from_euler(glam::EulerRot::XYZ, 0.6, 0.7, 0.8),
        ),
    ];
    let rot111 = rots[1].1;
    macro_rules! bucket {
        ($b:literal) => {{
            type TB = KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, $b>, 3, $b>;
            let mut line = format!("rot111 B={:<3}    ", $b);
            for back in [1, 2] {
                let u = t - back;
                let prev = seq.read_scan(u).unwrap();
                let pts = transform_points(rot111, &prev.xyz);
                let qs = transform_points(
                    rot111 * poses.velo_t_from_velo_u(u as usize, t as usize),
                    &cur.xyz,
                );
                let c0 = cpu_ns();
                let tree = TB::new_from_slice(&pts).unwrap();
                let c1 = cpu_ns();
                let mut s = 0u64;
                for q in &qs {
                    s += tree
                        .query(q)
                        .nearest_one::<SquaredEuclidean<f32>>()
                        .execute()
                        .item as u64;
                }
                let c2 = cpu_ns();
                line += &format!(
                    "  t-{back}: build {:5.2} ms, {:4.0} ns/q [{}]",
                    (c1 - c0) as f64 / 1e6,
                    (c2 - c1) as f64 / qs.len() as f64,
                    s % 1000
                );
            }
            println!("{line}");
        }};
    }
    bucket!(8);
    bucket!(16);
    bucket!(32);
    bucket!(64);
    bucket!(128);
    if a.len() > 4 {
        return;
    }
    for (name, rot) in rots {
        let mut line = format!("{name:16}");
        for back in [1, 2] {
            let u = t - back;
            let prev = seq.read_scan(u).unwrap();
            let pts = transform_points(rot, &prev.xyz);
            let m = rot * poses.velo_t_from_velo_u(u as usize, t as usize);
            let qs = transform_points(m, &cur.xyz);
            let c0 = cpu_ns();
            let tree = T16::new_from_slice(&pts).unwrap();
            let c1 = cpu_ns();
            let mut s = 0u64;
            for q in &qs {
                s += tree
                    .query(q)
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute()
                    .item as u64;
            }
            let c2 = cpu_ns();
            // Hinted: the previous query's neighbour bounds the search.
            let k1 = std::num::NonZeroUsize::new(1).unwrap();
            let mut prev_nn = 0usize;
            let mut s2 = 0u64;
            for q in &qs {
                let p = pts[prev_nn];
                let r2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                let r = tree
                    .query(q)
                    .nearest_n::<SquaredEuclidean<f32>>(k1)
                    .within(r2 * 1.0001 + 1e-9)
                    .execute();
                prev_nn = r[0].item as usize;
                s2 += prev_nn as u64;
            }
            let c3 = cpu_ns();
            line += &format!(
                " hinted {:4.0} ns/q [{}]",
                (c3 - c2) as f64 / qs.len() as f64,
                s2 % 1000
            );
            line += &format!(
                "  t-{back}: build {:5.2} ms, {:4.0} ns/q [{}]",
                (c1 - c0) as f64 / 1e6,
                (c2 - c1) as f64 / qs.len() as f64,
                s % 1000
            );
        }
        println!("{line}");
    }
}
