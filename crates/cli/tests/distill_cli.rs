//! `p2net distill` end to end on a tiny simulated dataset with a noisy
//! segmenter: the teacher's probabilities are those of `p2net refine
//! --write-scores` bit for bit, the student's run directory records its
//! teacher and works with refine, calibrate and bench, weight 0 is a plain
//! `p2net train` (the same weights), and bad teachers are refused.

use std::path::Path;
use std::process::Command;

mod support;
use support::{p2net, run_err, run_ok, s, write_noisy_scores};

const BUDGET: [&str; 10] = [
    "--epochs",
    "2",
    "--points",
    "3000",
    "--seed",
    "3",
    "--val-stride",
    "2",
    "--spatial",
    "2",
];

#[test]
fn distill_learns_from_the_teachers_refined_probabilities() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("data");
    let sc = tmp.path().join("scores");
    run_ok(p2net().args([
        "simulate",
        "--out",
        s(&d),
        "--sequences",
        "00-02",
        "--frames",
        "5",
        "--beams",
        "16",
        "--azimuth-steps",
        "256",
        "--seed",
        "7",
    ]));
    let seed = 13;
    println!("noisy scores seed {seed}");
    write_noisy_scores(&d, &sc, &["00", "01", "02"], seed);
    let common = |cmd: &mut Command, out: &Path| {
        cmd.args(["--dataset", s(&d), "--scores", s(&sc)])
            .args(["--train", "00,01", "--val", "02", "--out", s(out)])
            .args(BUDGET);
    };

    // The teacher: a wider network.
    let teacher = tmp.path().join("teacher");
    let mut cmd = p2net();
    cmd.arg("train").args(["--hidden", "32,32"]);
    common(&mut cmd, &teacher);
    run_ok(&mut cmd);

    let student = tmp.path().join("student");
    let mut cmd = p2net();
    cmd.args(["distill", "--teacher", s(&teacher), "--hidden", "8"]);
    common(&mut cmd, &student);
    run_ok(&mut cmd);

    // Its soft targets are the teacher's refinement of the training frames.
    let refined = tmp.path().join("teacher-refined");
    run_ok(
        p2net()
            .args(["refine", "--dataset", s(&d), "--scores", s(&sc)])
            .args(["--model", s(&teacher), "--sequences", "00,01"])
            .args(["--out", s(&refined), "--write-scores"]),
    );
    for seq in ["00", "01"] {
        for f in 0..5 {
            let name = format!("sequences/{seq}/scores/{f:06}.npy");
            assert_eq!(
                std::fs::read(refined.join(&name)).unwrap(),
                std::fs::read(student.join("teacher-scores").join(&name)).unwrap(),
                "{name}"
            );
        }
    }

    // The run names its teacher and is a run like any other.
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(student.join("config.json")).unwrap())
            .unwrap();
    assert_eq!(config["net"]["hidden"], serde_json::json!([8]));
    assert_eq!(config["extra"]["teacher"]["run"], s(&teacher));
    assert_eq!(config["extra"]["teacher"]["weight"], 0.5);
    let out = tmp.path().join("student-refined");
    run_ok(
        p2net()
            .args(["refine", "--dataset", s(&d), "--scores", s(&sc)])
            .args([
                "--model",
                s(&student),
                "--sequences",
                "02",
                "--out",
                s(&out),
            ]),
    );
    assert!(out.join("sequences/02/predictions/000004.label").is_file());
    run_ok(p2net().args([
        "calibrate",
        "--model",
        s(&student),
        "--dataset",
        s(&d),
        "--scores",
        s(&sc),
    ]));
    run_ok(p2net().args([
        "bench",
        "--dataset",
        s(&d),
        "--sequence",
        "02",
        "--scores",
        s(&sc),
        "--model",
        s(&student),
        "--precision",
        "auto",
        "--skip",
        "auto",
        "--frames",
        "2",
    ]));

    // A teacher share of 0 is the labels alone: `p2net train`'s weights.
    let zero = tmp.path().join("zero");
    let mut cmd = p2net();
    cmd.args(["distill", "--teacher", s(&teacher), "--hidden", "8"])
        .args(["--teacher-weight", "0"]);
    common(&mut cmd, &zero);
    run_ok(&mut cmd);
    let plain = tmp.path().join("plain");
    let mut cmd = p2net();
    cmd.args(["train", "--hidden", "8"]);
    common(&mut cmd, &plain);
    run_ok(&mut cmd);
    assert_eq!(
        std::fs::read(zero.join("best.safetensors")).unwrap(),
        std::fs::read(plain.join("best.safetensors")).unwrap(),
        "weight 0 should train as p2net train does"
    );
    // ... and the teacher's share changes what is learned.
    assert_ne!(
        std::fs::read(student.join("last.safetensors")).unwrap(),
        std::fs::read(plain.join("last.safetensors")).unwrap()
    );

    // Bad teachers and weights: clear errors, nothing trained.
    let bad = tmp.path().join("bad");
    let mut cmd = p2net();
    cmd.args(["distill", "--teacher", s(&tmp.path().join("nowhere"))]);
    common(&mut cmd, &bad);
    let err = run_err(&mut cmd);
    assert!(err.contains("--teacher"), "{err}");
    assert!(!bad.join("config.json").exists());
    let mut cmd = p2net();
    cmd.args([
        "distill",
        "--teacher",
        s(&teacher),
        "--teacher-weight",
        "1.5",
    ]);
    common(&mut cmd, &bad);
    let err = run_err(&mut cmd);
    assert!(err.contains("--teacher-weight"), "{err}");
}
