//! Writes synthetic 64 x 2048 LiDAR frames in SemanticKITTI layout, with
//! random scores, for `p2net bench` / `p2net features` when no simulator
//! output is at hand:
//! `cargo run --release -p p2net-temporal --example write_synthetic_dataset -- DATASET SCORES [FRAMES]`
//! (sequence 00; labels are not written).

use std::path::PathBuf;

use glam::{DMat4, DVec4};
use p2net_kitti::{Calib, ScoreDtype, write_calib, write_poses, write_scan, write_scores};
use p2net_temporal::synthetic;

fn main() {
    let mut args = std::env::args().skip(1);
    let root = PathBuf::from(args.next().expect("DATASET"));
    let scores_root = PathBuf::from(args.next().expect("SCORES"));
    let frames: usize = args.next().map_or(20, |s| s.parse().unwrap());
    let street = synthetic::Street::new(7, frames as f64 + 20.0);
    let dir = root.join("sequences/00");
    let tr = DMat4::from_cols(
        DVec4::new(0.0, 0.0, 1.0, 0.0),
        DVec4::new(-1.0, 0.0, 0.0, 0.0),
        DVec4::new(0.0, -1.0, 0.0, 0.0),
        DVec4::new(-0.004, -0.076, -0.27, 1.0),
    );
    let mut poses = Vec::new();
    for i in 0..frames {
        let scan = synthetic::scan(&street, i, 64, 2048, 11);
        write_scan(&dir.join(format!("velodyne/{i:06}.bin")), &scan).unwrap();
        let sc = synthetic::scores(scan.len(), 20, i as u64);
        write_scores(
            &scores_root.join(format!("sequences/00/scores/{i:06}.npy")),
            &sc,
            ScoreDtype::F32,
        )
        .unwrap();
        poses.push(tr * synthetic::pose(i) * tr.inverse());
        eprintln!("frame {i}: {} points", scan.len());
    }
    write_poses(&dir.join("poses.txt"), &poses).unwrap();
    let p = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    write_calib(&dir.join("calib.txt"), &Calib::new(tr, [p; 4])).unwrap();
}
