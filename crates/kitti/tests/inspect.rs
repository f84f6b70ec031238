//! `inspect_sequence` (what `p2net info` reports) on small hand-made
//! sequences: a clean one has no problems and the right counts; every kind
//! of inconsistency is listed, naming its file.

use glam::DMat4;
use p2net_kitti::{
    Calib, Dataset, LabelConfig, Scan, inspect_sequence, label_totals, write_calib, write_labels,
    write_poses, write_scan,
};

fn scan(n: usize) -> Scan {
    Scan {
        xyz: (0..n).map(|i| [i as f32 + 1.0, 0.5, -1.0]).collect(),
        remission: vec![0.25; n],
    }
}

/// Sequence `id` with scans of `sizes` points, labels (car = 10, road =
/// 40), poses and calib.
fn write_sequence(root: &std::path::Path, id: &str, sizes: &[usize]) {
    let seq = root.join("sequences").join(id);
    for (f, &n) in sizes.iter().enumerate() {
        write_scan(&seq.join(format!("velodyne/{f:06}.bin")), &scan(n)).unwrap();
        let labels: Vec<u32> = (0..n).map(|i| if i % 2 == 0 { 10 } else { 40 }).collect();
        write_labels(&seq.join(format!("labels/{f:06}.label")), &labels).unwrap();
    }
    write_poses(&seq.join("poses.txt"), &vec![DMat4::IDENTITY; sizes.len()]).unwrap();
    let p = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    write_calib(&seq.join("calib.txt"), &Calib::new(DMat4::IDENTITY, [p; 4])).unwrap();
}

#[test]
fn a_clean_sequence_has_its_counts_and_no_problems() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "00", &[4, 6, 5]);
    let ds = Dataset::open(dir.path()).unwrap();
    let config = LabelConfig::semantic_kitti();
    let info = inspect_sequence(&ds, "00", &config);
    assert!(info.problems.is_empty(), "{:?}", info.problems);
    assert_eq!(info.frames, 3);
    assert_eq!(
        (
            info.points_min,
            info.points_median,
            info.points_max,
            info.points_total
        ),
        (4, 5, 6, 15)
    );
    assert!(info.labels && info.poses && info.calib && !info.times);
    // car is train id 1, road 9: 8 and 7 of the 15 points.
    let totals = label_totals(&[info], config.num_classes());
    assert_eq!(
        (totals[1], totals[9], totals.iter().sum::<u64>()),
        (8, 7, 15)
    );
}

#[test]
fn every_inconsistency_is_listed_naming_its_file() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "00", &[4, 6, 5]);
    let seq = dir.path().join("sequences/00");
    // A torn scan, a label file of another length, a raw id beyond the
    // table, and too few poses.
    let torn = seq.join("velodyne/000001.bin");
    let mut bytes = std::fs::read(&torn).unwrap();
    bytes.truncate(bytes.len() - 3);
    std::fs::write(&torn, bytes).unwrap();
    write_labels(&seq.join("labels/000002.label"), &[10; 3]).unwrap();
    write_labels(&seq.join("labels/000000.label"), &[10, 10, 5000, 40]).unwrap();
    write_poses(&seq.join("poses.txt"), &[DMat4::IDENTITY; 2]).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let info = inspect_sequence(&ds, "00", &LabelConfig::semantic_kitti());
    let all = info.problems.join("\n");
    println!("{all}");
    assert!(
        all.contains("000001.bin") && all.contains("multiple of 16"),
        "{all}"
    );
    assert!(all.contains("000002.label"), "{all}");
    assert!(
        all.contains("000000.label") && all.contains("5000"),
        "{all}"
    );
    assert!(
        all.contains("poses.txt") && all.contains("2 poses for 3 scans"),
        "{all}"
    );
}
