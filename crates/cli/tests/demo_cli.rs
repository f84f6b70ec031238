//! `p2net demo` end to end at a tiny size: every stage runs, the report
//! has the documented shape, and a second run resumes instead of redoing.

use std::process::Command;

fn demo(out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args([
            "demo",
            "--quick",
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
    let methods: Vec<&str> = results
        .iter()
        .map(|r| r["method"].as_str().unwrap())
        .collect();
    assert_eq!(methods, ["none", "temporal-vote", "p2net", "p2net-fast"]);
    for r in results {
        assert_eq!(r["segmenter"], "pointnet");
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
        "p2net",
        "p2net_fast",
        "refine_total",
        "refine_total_fp32",
        "total",
    ] {
        assert!(timing[k].as_f64().unwrap() > 0.0, "{k}: {timing:?}");
    }
    let figures = report["figures"].as_array().unwrap();
    assert_eq!(figures.len(), 1);
    let png = std::fs::read(out.join(figures[0].as_str().unwrap())).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Table III") && md.contains("Table IV") && md.contains("simulated"));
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
            "paper",
            "prev1",
            "prev3",
            "neighbours3",
            "spatial8"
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
    let eval = Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(["eval", "--json", "--sequences", "04,05", "--dataset"])
        .arg(out.join("data"))
        .arg("--predictions")
        .arg(out.join("refined/pointnet/p2net"))
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
    assert_eq!(v["miou"].as_f64(), results[2]["miou"].as_f64());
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
