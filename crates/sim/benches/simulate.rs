//! Frames per second of the default HDL-64E-like sensor (64 x 2048 rays):
//! one frame ray cast against a built scene, rays in parallel.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use p2net_sim::{SequenceSim, SimConfig};

fn bench(c: &mut Criterion) {
    let cfg = SimConfig {
        frames: 20,
        seed: 1,
        ..SimConfig::default()
    };
    let sim = SequenceSim::new(&cfg, "00").expect("scene");
    let mut g = c.benchmark_group("simulate");
    g.throughput(Throughput::Elements(1));
    g.sample_size(20);
    let mut f = 0;
    g.bench_function("frame_64x2048", |b| {
        b.iter(|| {
            f = (f + 1) % cfg.frames;
            sim.scan(f).expect("frame")
        });
    });
    g.bench_function("scene_build_20_frames", |b| {
        b.iter(|| SequenceSim::new(&cfg, "00").expect("scene"));
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
