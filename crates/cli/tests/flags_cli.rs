//! Every numeric flag is range-checked while the arguments are parsed:
//! a bad value exits non-zero before any work (nothing is written), with a
//! message naming the flag and the allowed range.

use std::process::Command;

#[test]
fn bad_numbers_are_refused_naming_flag_and_range() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = out.to_str().unwrap();
    let train = ["train", "--dataset", "d", "--scores", "s", "--out", o];
    let base = [
        "train-base",
        "--arch",
        "pointnet",
        "--dataset",
        "d",
        "--out",
        o,
    ];
    let refine = [
        "refine",
        "--dataset",
        "d",
        "--scores",
        "s",
        "--sequences",
        "00",
        "--out",
        o,
    ];
    let predict = [
        "predict",
        "--model",
        "m",
        "--dataset",
        "d",
        "--sequences",
        "00",
        "--out",
        o,
    ];
    let simulate = ["simulate", "--out", o];
    let bench = ["bench", "--dataset", "d", "--sequence", "00"];
    let features = [
        "features",
        "--dataset",
        "d",
        "--scores",
        "s",
        "--sequence",
        "00",
        "--frame",
        "0",
        "--out",
        o,
    ];
    let render = [
        "render",
        "--dataset",
        "d",
        "--sequence",
        "00",
        "--frame",
        "0",
        "--out",
        o,
    ];
    let demo = ["demo", "--out", o];
    let ablate = ["ablate", "--dataset", "d", "--scores", "s", "--out", o];
    let demo_dataset = ["demo", "--dataset", "d", "--out", o];
    let subset = ["subset", "--dataset", "d", "--sequences", "00", "--out", o];
    let calibrate = [
        "calibrate",
        "--model",
        "m",
        "--dataset",
        "d",
        "--scores",
        "s",
    ];
    let positive = "finite number > 0";
    let count = "integer >= 1";
    let cases: Vec<(&[&str], &str, &str, &str)> = vec![
        (&train, "--lr", "-1", positive),
        (&train, "--lr", "nan", "finite"),
        (&train, "--lr", "inf", "finite"),
        (&train, "--lr", "0", positive),
        (&train, "--lr-decay", "0", "(0, 1]"),
        (&train, "--lr-decay", "1.5", "(0, 1]"),
        (&train, "--epochs", "0", count),
        (&train, "--points", "0", count),
        (&train, "--points", "-5", "integer"),
        (&train, "--prev", "0", "1..=16"),
        (&train, "--prev", "17", "1..=16"),
        (&train, "--neighbours", "0", "1..=16"),
        (&train, "--neighbours", "17", "1..=16"),
        (&train, "--spatial", "33", "0..=32"),
        (&train, "--spatial", "-1", "integer"),
        (&features, "--neighbours", "0", "1..=16"),
        (&features, "--spatial", "40", "0..=32"),
        (&ablate, "--epochs", "0", count),
        (&ablate, "--points", "0", count),
        (&ablate, "--lr", "0", positive),
        (&ablate, "--bench-frames", "0", count),
        (&ablate, "--hidden", "0", "1..=65536"),
        (&train, "--hidden", "64,0,32", "1..=65536"),
        (&train, "--val-stride", "0", count),
        (&train, "--prefetch", "0", "1..=64"),
        (&base, "--lr", "-0.1", positive),
        (&base, "--lr-decay", "2", "(0, 1]"),
        (&base, "--width", "0", "(0, 16]"),
        (&base, "--width", "-1", "(0, 16]"),
        (&base, "--npoint-scale", "0", "(0, 16]"),
        (&base, "--levels", "5", "1..=4"),
        (&base, "--points", "0", count),
        (&base, "--epochs", "0", count),
        (&refine, "--max-dist", "0", positive),
        (&refine, "--max-dist", "-0.5", positive),
        (&refine, "--prev", "17", "1..=16"),
        (&predict, "--points", "0", count),
        (&simulate, "--frames", "0", "1..=20000"),
        (&simulate, "--beams", "513", "1..=512"),
        (&simulate, "--azimuth-steps", "7", "8..=16384"),
        (&simulate, "--max-range", "4", "5..=1000"),
        (&simulate, "--max-range", "nan", "finite"),
        (&bench, "--frames", "0", count),
        (&bench, "--threads", "0", count),
        (&bench, "--prev", "0", "1..=16"),
        (&features, "--prev", "0", "1..=16"),
        (&render, "--extent", "0", positive),
        (&render, "--pixels", "0", "16..=8192"),
        (&calibrate, "--frame-stride", "0", count),
        (&calibrate, "--tolerance", "-1", "0..=100"),
        (&calibrate, "--tolerance", "nan", "finite"),
        (&demo, "--frames", "0", "1..=20000"),
        (&demo, "--base-epochs", "0", count),
        (&demo, "--p2net-epochs", "0", count),
        (&demo, "--beams", "0", "1..=512"),
        (&demo, "--azimuth-steps", "4", "8..=16384"),
        (&demo, "--bench-frames", "0", "1..=20000"),
        (&demo_dataset, "--frame-stride", "0", count),
        (&demo_dataset, "--max-frames", "0", count),
        (&subset, "--frame-stride", "0", count),
        (&subset, "--max-frames", "-2", "integer"),
    ];
    for (command, flag, value, range) in cases {
        let output = Command::new(env!("CARGO_BIN_EXE_p2net"))
            .args(command)
            .arg(format!("{flag}={value}"))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(
            output.status.code(),
            Some(2),
            "{} {flag}={value}: {stderr}",
            command[0]
        );
        assert!(
            stderr.contains(flag) && stderr.contains(range),
            "{} {flag}={value}: {stderr}",
            command[0]
        );
        assert!(!out.exists(), "{} {flag}={value} wrote {o}", command[0]);
    }
}
