//! Time of the PointNet++ geometry stages on one simulated frame:
//! `prof_geom DATA_DIR POINTS`.
use std::time::Instant;

use p2net_kitti::Dataset;
use p2net_models::segmenters::{ArchConfig, geom, random_subset};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(&a[1]).unwrap();
    let points: usize = a[2].parse().unwrap();
    let scan = ds.sequence("03").unwrap().read_scan(0).unwrap();
    let keep = random_subset(scan.len(), points, 0);
    let xyz: Vec<[f32; 3]> = keep.iter().map(|&i| scan.xyz[i as usize]).collect();
    for arch in [ArchConfig::pointnet2_small(20), ArchConfig::pointnet2(20)] {
        let ArchConfig::PointNet2(c) = &arch else {
            unreachable!()
        };
        let mut below = xyz.clone();
        println!("{} levels", c.levels.len());
        for l in &c.levels {
            let t = Instant::now();
            let idx = geom::farthest_point_sampling(&below, l.npoint, 0);
            let t_fps = t.elapsed().as_secs_f64();
            let centers: Vec<[f32; 3]> = idx.iter().map(|&i| below[i as usize]).collect();
            let t = Instant::now();
            let tree = geom::Tree::new(&below);
            let t_tree = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let _g = geom::ball_query_with(&tree, &centers, l.radius, l.nsample);
            let t_ball = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let _i = geom::three_nn_interp(&centers, &below);
            let t_nn = t.elapsed().as_secs_f64();
            println!(
                "  {} -> {}: fps {:.1} ms, tree {:.1} ms, ball {:.1} ms, 3nn {:.1} ms",
                below.len(),
                centers.len(),
                1e3 * t_fps,
                1e3 * t_tree,
                1e3 * t_ball,
                1e3 * t_nn
            );
            below = centers;
        }
    }
}
