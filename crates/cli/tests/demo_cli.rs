//! `p2net demo` end to end at a tiny size: every stage runs, the report
//! has the documented shape (with the cross-segmenter rows), and a second
//! run resumes instead of redoing; `--dataset` on the real KITTI frames and
//! on a broken dataset.

#[path = "reference/official.rs"]
mod official;

use std::process::Command;

fn demo(out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args([
            "demo",
            "--frames",
            "3",
            "--beams",
            "16",
            "--azimuth-steps",
            "256",
        ])
        .args([
            "--base-epochs",
            "1",
            "--p2net-epochs",
            "1",
            "--bench-frames",
            "2",
            "--out",
        ])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn tiny_demo_writes_the_report_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let first = demo(&out, &[]);
    let err = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{err}");

    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let results = report["results"].as_array().unwrap();
    let rows: Vec<(&str, &str, Option<&str>)> = results
        .iter()
        .map(|r| {
            (
                r["segmenter"].as_str().unwrap(),
                r["method"].as_str().unwrap(),
                r.get("p2net_trained_on").map(|v| v.as_str().unwrap()),
            )
        })
        .collect();
    // Each segmenter with every method, then the paper's cross rows: its
    // scores refined by the P²Net trained on the other's.
    let (pn, pn2) = (Some("pointnet"), Some("pointnet2"));
    assert_eq!(
        rows,
        [
            ("pointnet", "none", None),
            ("pointnet", "temporal-vote", None),
            ("pointnet", "rangenet-knn", None),
            ("pointnet", "rangenet-knn-temporal", None),
            ("pointnet", "p2net", pn),
            ("pointnet", "p2net-fast", pn),
            ("pointnet", "p2net", pn2),
            ("pointnet2", "none", None),
            ("pointnet2", "temporal-vote", None),
            ("pointnet2", "rangenet-knn", None),
            ("pointnet2", "rangenet-knn-temporal", None),
            ("pointnet2", "p2net", pn2),
            ("pointnet2", "p2net-fast", pn2),
            ("pointnet2", "p2net", pn),
        ]
    );
    for r in results {
        let miou = r["miou"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&miou), "{r}");
        assert_eq!(r["iou"].as_object().unwrap().len(), 19);
    }
    let timing = report["timing_ms_per_frame"].as_object().unwrap();
    for k in [
        "load",
        "align",
        "nn",
        "features",
        "pointnet",
        "pointnet2",
        "p2net",
        "p2net_fast",
        "refine_total",
        "refine_total_fp32",
        "total",
    ] {
        assert!(timing[k].as_f64().unwrap() > 0.0, "{k}: {timing:?}");
    }
    let figures = report["figures"].as_array().unwrap();
    assert_eq!(figures.len(), 2);
    let png = std::fs::read(out.join(figures[0].as_str().unwrap())).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Table III") && md.contains("Table IV") && md.contains("simulated"));
    // Ours beside the paper's, every cell filled.
    assert!(
        md.contains("| PointNet++ + P²Net (PointNet) | paper | 12.3 |"),
        "{md}"
    );
    assert!(!md.contains(" - ("), "{md}");
    assert!(md.contains(&format!("]({})", figures[0].as_str().unwrap())));
    // The small ablation: its rows in report.json, its table and plot in
    // the report.
    let rows: Vec<&str> = report["ablation"]["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        rows,
        [
            "none",
            "temporal-vote",
            "knn-vote",
            "rangenet-knn",
            "rangenet-knn-temporal",
            "paper",
            "prev1",
            "prev3",
            "neighbours3",
            "spatial8",
            "spatial8-balanced",
            "pool-spatial8",
            "pool-residual-spatial8"
        ]
    );
    assert!(
        md.contains("## Ablation") && md.contains("| prev3 |"),
        "{md}"
    );
    let plot = std::fs::read(out.join("ablation/ablation-prev.png")).unwrap();
    assert_eq!(&plot[1..4], b"PNG");
    assert!(md.contains("](ablation/ablation-prev.png)"));
    // The official metric on the refined files agrees with the report.
    let eval_miou = |refined: &str| {
        let eval = Command::new(env!("CARGO_BIN_EXE_p2net"))
            .args(["eval", "--json", "--sequences", "04,05", "--dataset"])
            .arg(out.join("data"))
            .arg("--predictions")
            .arg(out.join(refined))
            .output()
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
        v["miou"].as_f64()
    };
    assert_eq!(
        eval_miou("refined/pointnet/p2net"),
        results[4]["miou"].as_f64()
    );
    // The cross row is PointNet's scores through the other P²Net: its own
    // files, its own numbers.
    assert_eq!(
        eval_miou("refined/pointnet/p2net-trained-on-pointnet2"),
        results[6]["miou"].as_f64()
    );
    // The fast path ran calibrated and agrees with fp32 on most points.
    assert!(out.join("runs/p2net-pointnet/calibration.json").is_file());
    let agreement = report["fast"]["agreement"].as_f64().unwrap();
    assert!((0.9..=1.0).contains(&agreement), "{}", report["fast"]);

    // Again: everything is skipped and the results are the same.
    let second = demo(&out, &[]);
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(second.status.success(), "{err}");
    assert!(
        err.contains("done before, skipped") && !err.contains("p2net train-base"),
        "{err}"
    );
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(again["results"], report["results"]);

    // Other settings in the same directory are refused, not mixed in.
    let other = demo(&out, &["--seed", "5"]);
    assert!(!other.status.success());
    assert!(String::from_utf8_lossy(&other.stderr).contains("other settings"));
}

/// `p2net demo --dataset` on the real KITTI frames (../shared/realdata,
/// read in place): train the segmenter and P²Net on sequence 00, refine
/// 01, the official metric, `p2net bench` on real scans.
#[test]
fn demo_on_real_kitti_frames() {
    let Some(root) = p2net_testkit::mini_kitti("demo_on_real_kitti_frames") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let run = Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(["demo", "--dataset"])
        .arg(&root)
        .args(["--train", "00", "--val", "00", "--test", "01", "--quick"])
        .args([
            "--max-frames",
            "4",
            "--base-epochs",
            "1",
            "--p2net-epochs",
            "1",
        ])
        .args(["--bench-frames", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    // The dataset is checked before anything is trained.
    let info = err.find("p2net info").unwrap();
    assert!(info < err.find("p2net train-base").unwrap(), "{err}");

    // data/ links the first 4 scans of each sequence, poses bit for bit.
    for seq in ["00", "01"] {
        let src = root.join("sequences").join(seq);
        let view = out.join("data/sequences").join(seq);
        let frames = p2net_kitti::list_frames(&view.join("velodyne"), "bin").unwrap();
        assert_eq!(frames, [0, 1, 2, 3]);
        let link = std::fs::read_link(view.join("velodyne/000003.bin")).unwrap();
        assert_eq!(
            link,
            std::fs::canonicalize(src.join("velodyne/000003.bin")).unwrap()
        );
        let poses = p2net_kitti::read_poses(&view.join("poses.txt")).unwrap();
        let src_poses = p2net_kitti::read_poses(&src.join("poses.txt")).unwrap();
        assert_eq!(poses, src_poses[..4]);
    }

    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["simulated"], false);
    assert_eq!(
        report["dataset"].as_str().map(std::path::PathBuf::from),
        Some(std::fs::canonicalize(&root).unwrap())
    );
    let results = report["results"].as_array().unwrap();
    let rows: Vec<(&str, Option<&str>)> = results
        .iter()
        .map(|r| {
            (
                r["method"].as_str().unwrap(),
                r.get("p2net_trained_on").map(|v| v.as_str().unwrap()),
            )
        })
        .collect();
    assert_eq!(
        rows,
        [
            ("none", None),
            ("temporal-vote", None),
            ("rangenet-knn", None),
            ("rangenet-knn-temporal", None),
            ("p2net", Some("pointnet")),
            ("p2net-fast", Some("pointnet"))
        ]
    );
    assert_eq!(report["paper_table_iii"].as_array().unwrap().len(), 6);
    // The official flow (numpy reference) accepts the refined labels and
    // gives the report's numbers.
    if let Some(official) =
        official::official_metric(&out.join("data"), &out.join("refined/pointnet/p2net"), "01")
    {
        let ours = results[4]["miou"].as_f64().unwrap();
        let theirs = official["miou"].as_f64().unwrap();
        assert!((ours - theirs).abs() < 1e-9, "{ours} vs official {theirs}");
    }
    // Timed on real scans (~122k points each).
    let timing = report["timing_ms_per_frame"].as_object().unwrap();
    for k in ["nn", "pointnet", "p2net", "refine_total"] {
        assert!(timing[k].as_f64().unwrap() > 0.0, "{k}: {timing:?}");
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Beside the paper's Table III"), "{md}");
    assert!(
        md.contains("| PointNet + P²Net (PointNet++) | paper | 11.1 |"),
        "{md}"
    );
    assert!(!md.contains("**simulated**"), "{md}");
    println!("{}", String::from_utf8_lossy(&run.stdout));
}

/// A dataset problem stops `demo --dataset` at `p2net info`, naming the
/// file, before anything is trained.
#[test]
fn demo_on_a_broken_dataset_stops_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("data/sequences/00");
    let scan = p2net_kitti::Scan {
        xyz: vec![[1.0, 2.0, 3.0]; 8],
        remission: vec![0.5; 8],
    };
    for f in 0..3 {
        p2net_kitti::write_scan(&seq.join(format!("velodyne/00000{f}.bin")), &scan).unwrap();
    }
    // Scan 1 torn: 7 points and 5 bytes.
    let torn = seq.join("velodyne/000001.bin");
    let mut bytes = std::fs::read(&torn).unwrap();
    bytes.truncate(7 * 16 + 5);
    std::fs::write(&torn, bytes).unwrap();
    let out = dir.path().join("demo");
    let run = Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(["demo", "--quick", "--dataset"])
        .arg(dir.path().join("data"))
        .args(["--train", "00", "--val", "00", "--test", "00", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.contains("000001.bin") && err.contains("not a multiple of 16"),
        "{err}"
    );
    assert!(
        !out.join("runs").exists() && !err.contains("train-base"),
        "{err}"
    );

    // A dataset that is not there is named too.
    let missing = dir.path().join("no-such-dataset");
    let run = Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(["demo", "--quick", "--dataset"])
        .arg(&missing)
        .arg("--out")
        .arg(dir.path().join("demo2"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("no-such-dataset"),
        "{err}"
    );
}

/// `demo --dataset --scores`: a real, strong segmenter's scores (3D-MiniNet-
/// tiny's, real KITTI frames) refined without training any base segmenter,
/// without validation sequences: every baseline beside P²Net, P²Net's
/// pool head, and no paper's Table III (no PointNet here).
#[test]
fn demo_refines_an_external_segmenters_scores() {
    let Some(root) = p2net_testkit::mini_kitti("demo_refines_an_external_segmenters_scores") else {
        return;
    };
    let scores = root.join("../3d-mininet-tiny/scores");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let run = Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(["demo", "--dataset"])
        .arg(&root)
        .arg("--scores")
        .arg(&scores)
        .args(["--train", "00", "--val", "", "--test", "01"])
        .args(["--max-frames", "3", "--p2net-epochs", "1"])
        .args(["--bench-frames", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    assert!(
        !err.contains("train-base") && !err.contains("p2net predict"),
        "{err}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let rows: Vec<(&str, &str)> = report["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["segmenter"].as_str().unwrap(),
                r["method"].as_str().unwrap(),
            )
        })
        .collect();
    let methods = [
        "none",
        "temporal-vote",
        "rangenet-knn",
        "rangenet-knn-temporal",
        "p2net",
        "p2net-fast",
    ];
    assert_eq!(rows, methods.map(|m| ("external", m)));
    let config: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.join("runs/p2net-external/config.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(config["net"]["head"], "pool", "{config}");
    assert_eq!(config["val_sequences"], serde_json::json!([]));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(!md.contains("Beside the paper's Table III"), "{md}");
    assert!(md.contains("3d-mininet-tiny/scores"), "{md}");
    // Nothing of the segmenter was written under --out.
    assert!(!out.join("scores").exists() && !out.join("runs/external").exists());
}

/// `demo --oof`: one more PointNet per training sequence, trained on the
/// others, and the training sequences' scores are theirs: each equals what
/// that fold's segmenter predicts.
#[test]
fn demo_oof_scores_each_training_sequence_with_a_segmenter_that_did_not_see_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let run = demo(
        &out,
        &[
            "--quick", "--oof", "--train", "00,01", "--val", "08", "--test", "04",
        ],
    );
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    for held in ["00", "01"] {
        let config: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out.join(format!("runs/pointnet-without-{held}/config.json"))).unwrap(),
        )
        .unwrap();
        let other = if held == "00" { "01" } else { "00" };
        assert_eq!(config["train_sequences"], serde_json::json!([other]));
        // The demo's scores of `held` are the fold model's.
        let again = dir.path().join(format!("again-{held}"));
        let predict = Command::new(env!("CARGO_BIN_EXE_p2net"))
            .arg("predict")
            .arg("--model")
            .arg(out.join(format!("runs/pointnet-without-{held}")))
            .arg("--dataset")
            .arg(out.join("data"))
            .args(["--sequences", held, "--out"])
            .arg(&again)
            .output()
            .unwrap();
        assert!(
            predict.status.success(),
            "{}",
            String::from_utf8_lossy(&predict.stderr)
        );
        let frame = format!("sequences/{held}/scores/000000.npy");
        let demo_scores = std::fs::read(out.join("scores/pointnet").join(&frame)).unwrap();
        assert_eq!(
            demo_scores,
            std::fs::read(again.join(&frame)).unwrap(),
            "{held}"
        );
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("out-of-fold"), "{md}");
}
