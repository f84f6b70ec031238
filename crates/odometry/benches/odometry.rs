//! Odometry speed on the real KITTI scans of `../shared/realdata`
//! (skipped, saying why, where they are absent): one frame's
//! registration against the map of the frames before it.

use criterion::{Criterion, criterion_group, criterion_main};
use p2net_kitti::Dataset;
use p2net_odometry::{Odometry, OdometryConfig};

fn bench(c: &mut Criterion) {
    let Some(root) = p2net_testkit::mini_kitti("odometry bench") else {
        return;
    };
    let seq = Dataset::new(root).sequence("00").expect("sequence 00");
    let scans: Vec<_> = seq
        .frames
        .iter()
        .map(|&f| seq.read_scan(f).unwrap())
        .collect();
    // The map of frames 0..8, then frame 9 registered against it each
    // iteration (a clone of the state before it).
    let mut odometry = Odometry::new(OdometryConfig::default()).unwrap();
    for s in &scans[..scans.len() - 1] {
        odometry.register(&s.xyz, None, "bench").unwrap();
    }
    let last = scans.last().unwrap();
    c.bench_function("odometry register (real KITTI 00, ~122k points)", |b| {
        b.iter_batched(
            || odometry.clone(),
            |mut o| o.register(&last.xyz, None, "bench").unwrap(),
            criterion::BatchSize::LargeInput,
        );
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
