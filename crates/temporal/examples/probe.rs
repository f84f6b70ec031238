use kiddo::SquaredEuclidean;
use kiddo::kd_tree::KdTree;
use kiddo::leaf_strategies::{FlatVec, VecOfArenas};
use kiddo::stem_strategies::{Donnelly, Eytzinger};
use p2net_temporal::{synthetic, transform_points};
use std::time::Instant;

macro_rules! run {
    ($name:expr, $ty:ty, $pts:expr, $qs:expr) => {{
        let t0 = Instant::now();
        let tree: $ty = <$ty>::new_from_slice($pts).unwrap();
        let build = t0.elapsed();
        let t1 = Instant::now();
        let mut s = 0u64;
        for q in $qs.iter() {
            let r = tree
                .query(q)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute();
            s += r.item as u64;
        }
        println!(
            "{:30} build {:6.2} ms  query {:7.2} ms ({:.0} ns/q) {}",
            $name,
            build.as_secs_f64() * 1e3,
            t1.elapsed().as_secs_f64() * 1e3,
            t1.elapsed().as_nanos() as f64 / $qs.len() as f64,
            s % 7
        );
    }};
}

fn main() {
    let street = synthetic::Street::new(7, 30.0);
    let a = synthetic::scan(&street, 4, 64, 2048, 11);
    let b = synthetic::scan(&street, 5, 64, 2048, 11);
    let m = synthetic::pose(4).inverse() * synthetic::pose(5);
    let qs = transform_points(m, &b.xyz);
    println!("{} pts, {} queries", a.len(), qs.len());
    run!("eytz arenas 32", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 32>, 3, 32>, &a.xyz, qs);
    run!("eytz arenas 16", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 16>, 3, 16>, &a.xyz, qs);
    run!("eytz arenas 64", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 64>, 3, 64>, &a.xyz, qs);
    run!("eytz arenas 8", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 8>, 3, 8>, &a.xyz, qs);
    run!("eytz flat 32", KdTree<f32, u32, Eytzinger, FlatVec<f32, u32, 3, 32>, 3, 32>, &a.xyz, qs);
    run!("donnelly4 flat 32", KdTree<f32, u32, Donnelly<4>, FlatVec<f32, u32, 3, 32>, 3, 32>, &a.xyz, qs);
    for (name, rot) in [
        (
            "rot111",
            glam::DMat4::from_quat(glam::DQuat::from_rotation_arc(
                glam::DVec3::Z,
                glam::DVec3::ONE.normalize(),
            )),
        ),
        (
            "euler",
            glam::DMat4::from_euler(glam::EulerRot::XYZ, 0.6, 0.7, 0.8),
        ),
    ] {
        let ra = transform_points(rot, &a.xyz);
        let rq = transform_points(rot * m, &b.xyz);
        println!("{name}");
        run!("R eytz arenas 32", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 32>, 3, 32>, &ra, rq);
        run!("R eytz arenas 16", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 16>, 3, 16>, &ra, rq);
        run!("R eytz arenas 8", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 8>, 3, 8>, &ra, rq);
        run!("R donnelly4 flat 32", KdTree<f32, u32, Donnelly<4>, FlatVec<f32, u32, 3, 32>, 3, 32>, &ra, rq);
    }
    // self query
    run!("self eytz arenas 32", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 32>, 3, 32>, &a.xyz, a.xyz);
    {
        type T = KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 16>, 3, 16>;
        let tree: T = T::new_from_slice(&a.xyz).unwrap();
        let pts = &a.xyz;
        let t1 = Instant::now();
        let mut prev = 0u32;
        let mut s = 0u64;
        let k1 = std::num::NonZeroUsize::new(1).unwrap();
        for q in qs.iter() {
            let p = pts[prev as usize];
            let r2 = (p[0] - q[0]) * (p[0] - q[0])
                + (p[1] - q[1]) * (p[1] - q[1])
                + (p[2] - q[2]) * (p[2] - q[2]);
            let r = tree
                .query(q)
                .nearest_n::<SquaredEuclidean<f32>>(k1)
                .within(r2)
                .execute();
            prev = r[0].item;
            s += prev as u64;
        }
        println!(
            "hinted within 16: {:.0} ns/q {}",
            t1.elapsed().as_nanos() as f64 / qs.len() as f64,
            s % 7
        );
        let t1 = Instant::now();
        let mut s = 0u64;
        for q in qs.iter() {
            let r = tree
                .query(q)
                .nearest_one::<SquaredEuclidean<f32>>()
                .approx()
                .execute();
            s += r.item as u64;
        }
        println!(
            "approx 16: {:.0} ns/q {}",
            t1.elapsed().as_nanos() as f64 / qs.len() as f64,
            s % 7
        );
    }
    // distance stats
    let tree = p2net_temporal::FrameTree::build(&a.xyz, "a").unwrap();
    let nb = tree.nearest_all(&qs);
    let mut d: Vec<f32> = nb.dist2.iter().map(|x| x.sqrt()).collect();
    d.sort_by(f32::total_cmp);
    println!(
        "nn dist p50 {:.3} p90 {:.3} p99 {:.3} max {:.3}",
        d[d.len() / 2],
        d[d.len() * 9 / 10],
        d[d.len() * 99 / 100],
        d[d.len() - 1]
    );
}
