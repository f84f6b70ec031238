//! Inference time per frame at given sizes, untrained weights (the time does
//! not depend on them): `bench_infer DATA_DIR [PN_POINTS] [PN2_POINTS] [WIDTH] [REPS]`.

use std::time::Instant;

use burn::tensor::{Tensor, TensorData};
use p2net_kitti::Dataset;
use p2net_models::segmenters::{
    ArchConfig, Device, PointNet2Config, PointNetConfig, Segmenter, nets::PointNet,
};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(&a[1]).unwrap();
    let pn_points: usize = a.get(2).map(|s| s.parse().unwrap()).unwrap_or(50_000);
    let pn2_points: usize = a.get(3).map(|s| s.parse().unwrap()).unwrap_or(45_000);
    let width: f64 = a.get(4).map(|s| s.parse().unwrap()).unwrap_or(1.0);
    let reps: usize = a.get(5).map(|s| s.parse().unwrap()).unwrap_or(3);
    let seq = ds.sequence("03").unwrap();
    let scan = seq.read_scan(seq.frames[0]).unwrap();
    println!(
        "frame of {} points, {} threads",
        scan.len(),
        rayon::current_num_threads()
    );
    let device = Device::flex();
    let q = 20;
    for (arch, points) in [
        (
            ArchConfig::PointNet(PointNetConfig::paper(q).scaled(width)),
            pn_points,
        ),
        (
            ArchConfig::PointNet2(PointNet2Config::paper(q).scaled(width)),
            pn2_points,
        ),
    ] {
        let seg = Segmenter::untrained(&arch, &device).with_points(points);
        let _ = seg.infer_frame(&scan, 0).unwrap();
        let mut tot = p2net_models::segmenters::FrameTiming::default();
        for r in 0..reps {
            let (_, t) = seg.infer_frame(&scan, r as u64).unwrap();
            tot.add(&t);
        }
        let ms = |v: f64| 1000.0 * v / reps as f64;
        println!(
            "{} width {width} points {points}: {:.1} ms/frame (sample {:.1}, prepare {:.1}, network {:.1}, spread {:.1})",
            arch.name(),
            ms(tot.total()),
            ms(tot.sample),
            ms(tot.prepare),
            ms(tot.network),
            ms(tot.spread)
        );
        if let ArchConfig::PointNet(c) = &arch {
            println!(
                "  {} MMAC/frame",
                c.macs_per_point() * points as u64 / 1_000_000
            );
            // Stage breakdown of the PointNet forward.
            let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
            let net = PointNet::new(c, &mut rng, &device);
            let x: Vec<f32> = (0..points * 4).map(|i| (i % 97) as f32 * 0.1).collect();
            let x = Tensor::<2>::from_data(TensorData::new(x, [points, 4]), &device);
            for _ in 0..2 {
                let t = Instant::now();
                let local = net.local.forward(x.clone());
                let _ = local.clone().into_data();
                let t1 = t.elapsed().as_secs_f64();
                let g = net.global.forward(local.clone());
                let _ = g.clone().into_data();
                let t2a = t.elapsed().as_secs_f64();
                let ta = Instant::now();
                let a1 = g.clone().swap_dims(0, 1).max_dim(1);
                let _ = a1.into_data();
                let tb = ta.elapsed().as_secs_f64();
                let a2 = p2net_models::segmenters::nets::max_rows(g.clone());
                let _ = a2.into_data();
                let tc = ta.elapsed().as_secs_f64() - tb;
                println!(
                    "  max via transpose {:.1} ms, via pairwise tree {:.1} ms",
                    1e3 * tb,
                    1e3 * tc
                );
                let t2 = t.elapsed().as_secs_f64();
                let gm = p2net_models::segmenters::nets::max_rows(g);
                let _ = gm.clone().into_data();
                let t3 = t.elapsed().as_secs_f64();
                let hl = net.head_norm.forward(net.head_local.forward(local))
                    + net.head_global.forward(gm);
                let _ = hl.clone().into_data();
                let t4 = t.elapsed().as_secs_f64();
                let h = net
                    .out
                    .forward(net.head.forward(burn::tensor::activation::relu(hl)));
                let _ = h.into_data();
                let t5 = t.elapsed().as_secs_f64();
                println!(
                    "  local {:.1} global {:.1} max {:.1} head0 {:.1} head {:.1} ms",
                    1e3 * t1,
                    1e3 * (t2a - t1),
                    1e3 * (t3 - t2),
                    1e3 * (t4 - t3),
                    1e3 * (t5 - t4)
                );
            }
        }
    }
}
