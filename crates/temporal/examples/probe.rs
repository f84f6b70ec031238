//! Single-thread kd-tree variants on synthetic LiDAR frames (thread CPU
//! time from /proc/thread-self/schedstat, robust on a busy machine).
use kiddo::SquaredEuclidean;
use kiddo::kd_tree::KdTree;
use kiddo::leaf_strategies::{FlatVec, VecOfArenas};
use kiddo::stem_strategies::{Donnelly, Eytzinger};
use p2net_temporal::{synthetic, transform_points, tree_rotation};

fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

macro_rules! run {
    ($name:expr, $ty:ty, $pts:expr, $qs:expr) => {{
        let mut best_b = u64::MAX;
        let mut best_q = u64::MAX;
        let mut s = 0u64;
        for _ in 0..3 {
            let t0 = cpu_ns();
            let tree: $ty = <$ty>::new_from_slice($pts).unwrap();
            let t1 = cpu_ns();
            for q in $qs.iter() {
                let r = tree
                    .query(q)
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute();
                s = s.wrapping_add(r.item as u64);
            }
            let t2 = cpu_ns();
            best_b = best_b.min(t1 - t0);
            best_q = best_q.min(t2 - t1);
        }
        println!(
            "{:28} build {:6.2} ms  query {:4.0} ns/q  [{}]",
            $name,
            best_b as f64 / 1e6,
            best_q as f64 / $qs.len() as f64,
            s % 1000
        );
    }};
}

fn main() {
    let street = synthetic::Street::new(7, 30.0);
    let a = synthetic::scan(&street, 4, 64, 2048, 11);
    let b = synthetic::scan(&street, 5, 64, 2048, 11);
    let m = synthetic::pose(4).inverse() * synthetic::pose(5);
    let rot = tree_rotation();
    let qs = transform_points(m, &b.xyz);
    let ra = transform_points(rot, &a.xyz);
    let rq = transform_points(rot * m, &b.xyz);
    println!("{} points, {} queries", a.len(), qs.len());
    // Frame 3 queried against frame 5 as well (t-2).
    let c = synthetic::scan(&street, 3, 64, 2048, 11);
    let m2 = synthetic::pose(3).inverse() * synthetic::pose(5);
    let rc = transform_points(rot, &c.xyz);
    let rq2 = transform_points(rot * m2, &b.xyz);
    type T16 = KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 16>, 3, 16>;
    run!("t-1 unrotated", T16, &a.xyz, qs);
    run!("t-1 eytz arenas 8", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 8>, 3, 8>, &ra, rq);
    run!("t-1 eytz arenas 24", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 24>, 3, 24>, &ra, rq);
    run!("t-1 eytz arenas 32", KdTree<f32, u32, Eytzinger, VecOfArenas<f32, u32, 3, 32>, 3, 32>, &ra, rq);
    run!("t-1 eytz flat 16", KdTree<f32, u32, Eytzinger, FlatVec<f32, u32, 3, 16>, 3, 16>, &ra, rq);
    run!("t-1 donnelly3 flat 16", KdTree<f32, u32, Donnelly<3>, FlatVec<f32, u32, 3, 16>, 3, 16>, &ra, rq);
    run!("self queries", T16, &ra, ra);
    run!("t-1 scan order", T16, &ra, rq);
    run!("t-2 scan order", T16, &rc, rq2);
    let mut shuffled = rq2.clone();
    let mut rng = synthetic::SplitMix(5);
    for i in (1..shuffled.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        shuffled.swap(i, j);
    }
    run!("t-2 shuffled", T16, &rc, shuffled);
    let morton = |p: &[f32; 3]| -> u64 {
        let mut code = 0u64;
        let q: Vec<u64> = p
            .iter()
            .map(|v| (((v + 100.0) * 50.0).clamp(0.0, 1048575.0)) as u64)
            .collect();
        for bit in 0..20 {
            for (a, v) in q.iter().enumerate() {
                code |= ((v >> bit) & 1) << (3 * bit + a);
            }
        }
        code
    };
    let mut sorted = rq2.clone();
    sorted.sort_by_key(|p| morton(p));
    run!("t-2 morton", T16, &rc, sorted);
    // azimuth-major order (column by column)
    let mut col = Vec::with_capacity(rq2.len());
    let mut idx: Vec<usize> = (0..rq2.len()).collect();
    idx.sort_by(|&x, &y| {
        b.xyz[x][1]
            .atan2(b.xyz[x][0])
            .total_cmp(&b.xyz[y][1].atan2(b.xyz[y][0]))
    });
    for i in idx {
        col.push(rq2[i]);
    }
    run!("t-2 azimuth order", T16, &rc, col);
}
