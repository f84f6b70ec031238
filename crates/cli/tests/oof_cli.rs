//! Out-of-fold scores: `p2net predict` with several segmenters scores each
//! sequence with the first one that did not train on it, byte for byte the
//! scores that model alone writes; a sequence every model saw is refused.

use std::path::Path;
use std::process::Command;

fn p2net(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = p2net(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn each_sequence_is_scored_by_a_model_that_did_not_see_it() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    ok(&[
        "simulate",
        "--out",
        s(&data),
        "--sequences",
        "00-02",
        "--frames",
        "2",
        "--beams",
        "8",
        "--azimuth-steps",
        "256",
        "--seed",
        "2",
    ]);
    // Two folds: A trained on 00, B on 01.
    let fold = |train: &str, name: &str| {
        let run = tmp.path().join(name);
        ok(&[
            "train-base",
            "--arch",
            "pointnet",
            "--dataset",
            s(&data),
            "--train",
            train,
            "--val",
            "",
            "--out",
            s(&run),
            "--points",
            "512",
            "--epochs",
            "1",
            "--width",
            "0.25",
            "--seed",
            "3",
        ]);
        run
    };
    let (a, b) = (fold("00", "a"), fold("01", "b"));
    let oof = tmp.path().join("oof");
    let v: serde_json::Value = serde_json::from_str(&ok(&[
        "predict",
        "--model",
        s(&a),
        "--model",
        s(&b),
        "--dataset",
        s(&data),
        "--sequences",
        "00-02",
        "--out",
        s(&oof),
        "--json",
    ]))
    .unwrap();
    let by: Vec<&str> = v["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|q| q["model"].as_str().unwrap())
        .collect();
    // 00: B (A trained on it); 01: A; 02: neither trained on it, the first.
    assert_eq!(by, [s(&b), s(&a), s(&a)]);
    let alone = |model: &Path, seq: &str| {
        let out = tmp.path().join(format!("alone-{seq}"));
        ok(&[
            "predict",
            "--model",
            s(model),
            "--dataset",
            s(&data),
            "--sequences",
            seq,
            "--out",
            s(&out),
        ]);
        out
    };
    for (seq, model) in [("00", &b), ("01", &a), ("02", &a)] {
        let single = alone(model, seq);
        for f in 0..2 {
            let rel = format!("sequences/{seq}/scores/{f:06}.npy");
            assert_eq!(
                std::fs::read(oof.join(&rel)).unwrap(),
                std::fs::read(single.join(&rel)).unwrap(),
                "{rel}"
            );
        }
    }
    // Every model trained on 00: refused, naming the sequence.
    let out = p2net(&[
        "predict",
        "--model",
        s(&a),
        "--model",
        s(&a),
        "--dataset",
        s(&data),
        "--sequences",
        "00",
        "--out",
        s(&tmp.path().join("x")),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("sequence 00: every --model trained on it"),
        "{err}"
    );
    assert!(!tmp.path().join("x").exists());
}
