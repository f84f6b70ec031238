//! Tree build, nearest-neighbour queries and the feature matrix on
//! synthetic 64 x 2048 LiDAR frames (~128k points); kiddo's tree on the
//! same points in the same run for the ratio (`build_kiddo_rotated`,
//! `query_all_kiddo_rotated`: what `FrameTree` used before).
//! `cargo bench -p p2net-temporal --bench nn`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use kiddo::SquaredEuclidean;
use p2net_temporal::{
    CorrespondenceStream, Features, FrameTree, nearest_others, synthetic, transform_points,
};

fn frames() -> Vec<(glam::DMat4, p2net_kitti::Scan, p2net_kitti::Scores)> {
    let street = synthetic::Street::new(7, 40.0);
    (0..3)
        .map(|i| {
            let scan = synthetic::scan(&street, 10 + i, 64, 2048, 11);
            let scores = synthetic::scores(scan.len(), 20, i as u64);
            (synthetic::pose(10 + i), scan, scores)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let f = frames();
    let (prev, cur) = (&f[1], &f[2]);
    println!("points: previous {}, current {}", prev.1.len(), cur.1.len());
    let mut g = c.benchmark_group("nn");
    g.sample_size(20);
    g.bench_function("build", |b| {
        b.iter(|| FrameTree::build(black_box(&prev.1.xyz), "prev").unwrap());
    });
    let tree = FrameTree::build(&prev.1.xyz, "prev").unwrap();
    let u_from_t = prev.0.inverse() * cur.0;
    let queries = transform_points(tree.rotation() * u_from_t, &cur.1.xyz);
    g.bench_function("align", |b| {
        b.iter(|| transform_points(black_box(tree.rotation() * u_from_t), &cur.1.xyz));
    });
    g.bench_function("query_all", |b| {
        b.iter(|| tree.nearest_all_prepared(black_box(&queries)));
    });
    // kiddo on the unrotated coordinates, one thread, for comparison.
    type Plain = kiddo::ImmutableKdTree<f32, 3>;
    let plain: Plain = Plain::new_from_slice(&prev.1.xyz).unwrap();
    let plain_q = transform_points(u_from_t, &cur.1.xyz);
    g.bench_function("query_1thread_unrotated", |b| {
        b.iter(|| {
            plain_q
                .iter()
                .map(|q| {
                    plain
                        .query(q)
                        .nearest_one::<SquaredEuclidean<f32>>()
                        .execute()
                        .item as u64
                })
                .sum::<u64>()
        });
    });
    // The previous implementation, for the same-run ratio: kiddo over the
    // same rotated points, parallel chunks of 4096 queries in scan order.
    let kiddo_rotated: Plain = Plain::new_from_slice(tree.points()).unwrap();
    g.bench_function("query_all_kiddo_rotated", |b| {
        use rayon::prelude::*;
        b.iter(|| {
            queries
                .par_chunks(4096)
                .map(|qs| {
                    qs.iter()
                        .map(|q| {
                            kiddo_rotated
                                .query(q)
                                .nearest_one::<SquaredEuclidean<f32>>()
                                .execute()
                                .item as u64
                        })
                        .sum::<u64>()
                })
                .sum::<u64>()
        });
    });
    g.bench_function("build_kiddo_rotated", |b| {
        b.iter(|| Plain::new_from_slice(black_box(tree.points())).unwrap());
    });
    // One query at a time: no previous neighbour to start from.
    g.bench_function("query_1thread_rotated_no_hint", |b| {
        b.iter(|| {
            queries
                .iter()
                .map(|q| tree.nearest_one(q).0 as u64)
                .sum::<u64>()
        });
    });
    // A whole step: K = 2 previous frames, then the features.
    let mut stream = CorrespondenceStream::new(2).unwrap();
    stream
        .push("0", f[0].0, f[0].1.clone(), f[0].2.clone())
        .unwrap();
    stream
        .push("1", f[1].0, f[1].1.clone(), f[1].2.clone())
        .unwrap();
    let step = stream
        .push("2", f[2].0, f[2].1.clone(), f[2].2.clone())
        .unwrap();
    // The spatial neighbours of the default feature: each point's 8
    // nearest others in its own frame, by the leaf tree (what the stream
    // runs: `spatial8`, and its search alone: `spatial8_search`) and by
    // kiddo (what it ran before), in the same run.
    let own = FrameTree::build(&cur.1.xyz, "cur").unwrap();
    g.bench_function("spatial8", |b| {
        b.iter(|| nearest_others(black_box(&own), 8, None));
    });
    let k9 = std::num::NonZeroUsize::new(9).unwrap();
    g.bench_function("spatial8_search", |b| {
        b.iter(|| {
            let n = own.len();
            let (mut i, mut d) = (vec![0u32; n * 9], vec![0f32; n * 9]);
            own.nearest_k_into(black_box(own.points()), k9, &mut i, &mut d);
            i
        });
    });
    let kiddo_own: Plain = Plain::new_from_slice(own.points()).unwrap();
    g.bench_function("spatial8_kiddo", |b| {
        b.iter(|| {
            use rayon::prelude::*;
            own.points()
                .par_iter()
                .map(|q| {
                    kiddo_own
                        .query(q)
                        .nearest_n::<SquaredEuclidean<f32>>(k9)
                        .execute()
                        .into_iter()
                        .map(|r| r.item as u64)
                        .sum::<u64>()
                })
                .sum::<u64>()
        });
    });
    let mut out = Features::empty();
    g.bench_function("features_k2", |b| {
        b.iter(|| step.features_into(black_box(&mut out)));
    });
    g.bench_function("step_k2_build_query_features", |b| {
        b.iter(|| {
            let mut s = CorrespondenceStream::new(2).unwrap();
            s.push("0", f[0].0, f[0].1.clone(), f[0].2.clone()).unwrap();
            s.push("1", f[1].0, f[1].1.clone(), f[1].2.clone()).unwrap();
            let st = s.push("2", f[2].0, f[2].1.clone(), f[2].2.clone()).unwrap();
            st.features_into(&mut out);
        });
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
