//! Times the pipeline on synthetic 64 x 2048 LiDAR frames (no dataset
//! needed): `cargo run --release -p p2net-temporal --example synthetic_bench
//! [FRAMES] [K]`.

use p2net_temporal::bench::{BenchFrame, bench_frames, machine};
use p2net_temporal::synthetic;

fn main() {
    let mut args = std::env::args().skip(1);
    let frames: usize = args.next().map_or(10, |s| s.parse().unwrap());
    let k: usize = args.next().map_or(2, |s| s.parse().unwrap());
    let street = synthetic::Street::new(7, frames as f64 + 10.0);
    let data: Vec<BenchFrame> = (0..frames)
        .map(|i| {
            let scan = synthetic::scan(&street, i, 64, 2048, 11);
            let scores = synthetic::scores(scan.len(), 20, i as u64);
            BenchFrame {
                label: format!("synthetic frame {i}"),
                world_from_velo: synthetic::pose(i),
                scan,
                scores,
            }
        })
        .collect();
    let report = bench_frames(
        data.into_iter().map(Ok),
        p2net_temporal::FeatureLayout::paper(k),
        &mut [],
        |_| {},
    )
    .unwrap();
    println!("machine: {}", machine());
    println!(
        "frames {} points_mean {:.0}, K = {k}",
        report.frames, report.points_mean
    );
    for (s, v) in report.stages.iter().zip(&report.median_ms) {
        println!("{s:>10}: {v:8.2} ms");
    }
    println!(
        "nn build {:.2} ms, nn query {:.2} ms (overlapping)",
        report.nn_build_ms, report.nn_query_ms
    );
    if let Some(c) = report.cpu_ms {
        println!(
            "cpu ms (all threads): align+nn {:.2}, features {:.2}",
            c[1], c[2]
        );
    }
}
