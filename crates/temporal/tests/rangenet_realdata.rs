//! The RangeNet++ kNN on the real shared frames (../shared/realdata, read
//! in place, never copied): with 3D-MiniNet-tiny's scores and its own
//! settings (k = 7, 7 x 7, sigma 1, cut-off 2 m, 64 x 2048, +3 / -25
//! degrees) the labels must be the ones its repository's kNN wrote
//! (`3d-mininet-tiny/knn/`) on at least 99.9 % of every frame's points.

use p2net_kitti::{Dataset, LabelConfig, read_labels, semantic_id};
use p2net_temporal::{RangenetKnn, RangenetKnnStream, load_frame, rangenet_knn};

const MIN_AGREEMENT: f64 = 0.999;

#[test]
fn reproduces_the_reference_knn_labels_on_real_frames() {
    let Some((kitti, mininet)) =
        p2net_testkit::mini_kitti_and_mininet("reproduces_the_reference_knn_labels_on_real_frames")
    else {
        return;
    };
    let config = LabelConfig::semantic_kitti();
    let q = config.num_classes();
    let ds = Dataset::open(&kitti).unwrap();
    let scores = Dataset::open(mininet.join("scores")).unwrap();
    let params = RangenetKnn::mininet();
    let mut worst = 1.0f64;
    let mut frames = 0;
    let mut ms = Vec::new();
    for id in ["00", "01"] {
        let seq = ds.sequence(id).unwrap();
        for &f in &seq.frames {
            let (scan, sc) = load_frame(&seq, Some(&scores), f, q).unwrap();
            let t0 = std::time::Instant::now();
            let ours = rangenet_knn(&scan.xyz, &sc, &params).unwrap();
            ms.push(t0.elapsed().as_secs_f64() * 1e3);
            let reference = mininet
                .join("knn/sequences")
                .join(id)
                .join("predictions")
                .join(format!("{f:06}.label"));
            let reference = read_labels(&reference, Some(scan.len())).unwrap();
            let same = ours
                .iter()
                .zip(&reference)
                .filter(|(t, r)| config.train_to_raw(**t as usize) == semantic_id(**r))
                .count();
            let agreement = same as f64 / scan.len() as f64;
            println!(
                "sequence {id} frame {f:06}: {same} of {} points agree ({:.4} %)",
                scan.len(),
                100.0 * agreement
            );
            worst = worst.min(agreement);
            frames += 1;
        }
    }
    println!("worst frame: {:.4} % over {frames} frames", 100.0 * worst);
    ms.sort_by(f64::total_cmp);
    println!(
        "wall time per frame (median, {} rayon threads): {:.1} ms",
        rayon::current_num_threads(),
        ms[ms.len() / 2]
    );
    assert_eq!(frames, 20);
    assert!(worst >= MIN_AGREEMENT, "worst agreement {worst}");
}

/// The temporal version on the real frames: at frame 0 it is the
/// single-frame vote, later it differs on some points but stays close to
/// it (the previous frames vote only where they agree in range).
#[test]
fn temporal_version_runs_on_real_frames() {
    let Some((kitti, mininet)) =
        p2net_testkit::mini_kitti_and_mininet("temporal_version_runs_on_real_frames")
    else {
        return;
    };
    let q = LabelConfig::semantic_kitti().num_classes();
    let seq = Dataset::open(&kitti).unwrap().sequence("00").unwrap();
    let poses = seq.poses().unwrap();
    let scores = Dataset::open(mininet.join("scores")).unwrap();
    let params = RangenetKnn::mininet();
    let mut stream = RangenetKnnStream::new(params, 2).unwrap();
    for &f in &seq.frames[..4] {
        let (scan, sc) = load_frame(&seq, Some(&scores), f, q).unwrap();
        let t0 = std::time::Instant::now();
        let temporal = stream
            .push(poses.world_from_velo(f as usize), &scan.xyz, &sc)
            .unwrap();
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let single = rangenet_knn(&scan.xyz, &sc, &params).unwrap();
        let differ = temporal.iter().zip(&single).filter(|(a, b)| a != b).count();
        let share = differ as f64 / scan.len() as f64;
        println!(
            "frame {f}: temporal differs from single-frame on {differ} points ({:.3} %), {ms:.1} ms",
            100.0 * share
        );
        if f == seq.frames[0] {
            assert_eq!(differ, 0);
        } else {
            assert!(differ > 0 && share < 0.05, "{differ} points differ");
        }
    }
}
