//! A dataset without poses (the real KITTI scans of
//! `../shared/realdata/mini-kitti`, linked without their `poses.txt`):
//! `p2net refine` says which flag it needs; with `--poses odometry` it
//! scores within 0.2 mIoU points of the shipped SuMa poses behind
//! 3D-MiniNet-tiny's scores; `p2net odometry` writes the SemanticKITTI
//! files, reuses them, and never writes over a dataset's own poses.

mod support;

use std::path::Path;

use support::{p2net, run_err, run_ok, s};

/// `kitti`'s sequences 00 and 01 without `poses.txt` (links to the scans,
/// labels and calib).
fn without_poses(kitti: &Path, root: &Path) {
    for id in ["00", "01"] {
        let dir = root.join("sequences").join(id);
        std::fs::create_dir_all(&dir).unwrap();
        for name in ["velodyne", "labels", "calib.txt"] {
            let target =
                std::fs::canonicalize(kitti.join("sequences").join(id).join(name)).unwrap();
            std::os::unix::fs::symlink(target, dir.join(name)).unwrap();
        }
    }
}

fn refine_miou(dataset: &Path, scores: &Path, out: &Path, extra: &[&str]) -> f64 {
    let (stdout, _) = run_ok(
        p2net()
            .args([
                "refine",
                "--method",
                "rangenet-knn-temporal",
                "--sequences",
                "00,01",
                "--json",
            ])
            .args([
                "--dataset",
                s(dataset),
                "--scores",
                s(scores),
                "--out",
                s(out),
            ])
            .args(extra),
    );
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    v["miou"].as_f64().unwrap()
}

#[test]
fn a_dataset_without_poses_refines_with_poses_odometry() {
    let test = "a_dataset_without_poses_refines_with_poses_odometry";
    let Some((kitti, mininet)) = p2net_testkit::mini_kitti_and_mininet(test) else {
        return;
    };
    let scores = mininet.join("scores");
    let tmp = tempfile::tempdir().unwrap();
    let bare = tmp.path().join("bare");
    without_poses(&kitti, &bare);

    let err = run_err(
        p2net()
            .args(["refine", "--method", "temporal-vote", "--sequences", "00"])
            .args([
                "--dataset",
                s(&bare),
                "--scores",
                s(&scores),
                "--out",
                s(&tmp.path().join("x")),
            ]),
    );
    assert!(
        err.contains("poses.txt") && err.contains("--poses odometry"),
        "{err}"
    );

    let shipped = refine_miou(&kitti, &scores, &tmp.path().join("shipped"), &[]);
    let out = tmp.path().join("odometry");
    let estimated = refine_miou(&bare, &scores, &out, &["--poses", "odometry"]);
    println!(
        "rangenet-knn-temporal mIoU: SuMa poses {:.2}, --poses odometry {:.2}",
        100.0 * shipped,
        100.0 * estimated
    );
    assert!(
        (shipped - estimated).abs() <= 0.002,
        "{shipped} vs {estimated}"
    );
    // The cache is a SemanticKITTI poses directory beside the outputs.
    for id in ["00", "01"] {
        let dir = out.join("sequences").join(id);
        assert!(dir.join("poses.txt").is_file() && dir.join("calib.txt").is_file());
    }
    // ... and serves --poses DIR as it is.
    let again = refine_miou(
        &bare,
        &scores,
        &tmp.path().join("again"),
        &["--poses", s(&out)],
    );
    assert_eq!(again, estimated);
}

#[test]
fn odometry_writes_reuses_and_never_overwrites() {
    let test = "odometry_writes_reuses_and_never_overwrites";
    let Some(kitti) = p2net_testkit::mini_kitti(test) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let bare = tmp.path().join("bare");
    without_poses(&kitti, &bare);
    let out = tmp.path().join("poses");
    let (stdout, stderr) = run_ok(
        p2net()
            .args(["odometry", "--sequences", "00", "--json"])
            .args(["--dataset", s(&bare), "--out", s(&out)]),
    );
    assert!(stderr.contains("sequence 00: 10 frames, path"), "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["sequences"][0]["frames"], 10);
    let poses = p2net_kitti::read_poses(&out.join("sequences/00/poses.txt")).unwrap();
    assert_eq!(poses.len(), 10);
    // Camera frame through calib's Tr: the first pose is the identity.
    assert!(
        poses[0].abs_diff_eq(glam::DMat4::IDENTITY, 1e-9),
        "{:?}",
        poses[0]
    );
    let (_, stderr) = run_ok(p2net().args(["odometry", "--sequences", "00"]).args([
        "--dataset",
        s(&bare),
        "--out",
        s(&out),
    ]));
    assert!(stderr.contains("already"), "{stderr}");
    // Into the dataset itself, or over poses it did not write: refused.
    let other = tmp.path().join("other");
    std::fs::create_dir_all(other.join("sequences/00")).unwrap();
    std::fs::copy(
        kitti.join("sequences/00/poses.txt"),
        other.join("sequences/00/poses.txt"),
    )
    .unwrap();
    for target in [&kitti, &other] {
        let before = std::fs::read(kitti.join("sequences/00/poses.txt")).unwrap();
        let err = run_err(p2net().args(["odometry", "--sequences", "00"]).args([
            "--dataset",
            s(&kitti),
            "--out",
            s(target),
        ]));
        assert!(err.contains("never overwrites"), "{err}");
        assert_eq!(
            std::fs::read(kitti.join("sequences/00/poses.txt")).unwrap(),
            before
        );
    }
}
