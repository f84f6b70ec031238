//! `p2net ablate` end to end on a tiny simulated dataset with a noisy
//! segmenter: the files, rows consistent with the plain commands (`paper`
//! = `p2net train` + `refine` + `eval` with the same seed, `none` = `eval`
//! of the raw scores), parameters by hand, a rerun that trains nothing,
//! refusals of bad variants; and a variant run through `bench`,
//! `calibrate` and the int8 path.

use std::path::Path;
use std::process::Command;

mod support;
use support::{p2net, run_err, run_ok, s, write_noisy_scores};

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("bad JSON {e}: {s}"))
}

/// The budget every variant trains with (and the plain `p2net train`).
const BUDGET: [&str; 12] = [
    "--epochs",
    "4",
    "--points",
    "4000",
    "--lr",
    "0.005",
    "--seed",
    "4",
    "--hidden",
    "32,32",
    "--val-stride",
    "2",
];

fn ablate(d: &Path, sc: &Path, out: &Path, variants: &str) -> Command {
    ablate_with(d, sc, out, variants, &BUDGET)
}

fn ablate_with(d: &Path, sc: &Path, out: &Path, variants: &str, budget: &[&str]) -> Command {
    let mut cmd = p2net();
    cmd.args(["ablate", "--dataset", s(d), "--scores", s(sc)])
        .args(["--train", "00,01", "--val", "02", "--test", "03"])
        .args(["--out", s(out), "--bench-frames", "2", "--json"])
        .arg(format!("--variants={variants}"))
        .args(budget);
    cmd
}

fn eval_json(d: &Path, pred: &Path) -> serde_json::Value {
    let (out, _) = run_ok(p2net().args([
        "eval",
        "--dataset",
        s(d),
        "--predictions",
        s(pred),
        "--sequences",
        "03",
        "--json",
    ]));
    json(&out)
}

/// Trainable parameters of an MLP `widths` with BatchNorm after every
/// hidden layer, by hand.
fn params(widths: &[u64]) -> u64 {
    let linear: u64 = widths.windows(2).map(|w| w[0] * w[1] + w[1]).sum();
    let norms: u64 = widths[1..widths.len() - 1].iter().map(|h| 2 * h).sum();
    linear + norms
}

#[test]
fn ablation_rows_match_the_plain_commands() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("data");
    let sc = tmp.path().join("scores");
    let out = tmp.path().join("ablation");
    run_ok(p2net().args([
        "simulate",
        "--out",
        s(&d),
        "--sequences",
        "00-03",
        "--frames",
        "6",
        "--beams",
        "16",
        "--azimuth-steps",
        "384",
        "--seed",
        "5",
    ]));
    let seed = 11;
    println!("noisy scores seed {seed}");
    write_noisy_scores(&d, &sc, &["00", "01", "02", "03"], seed);

    // Bad variants: refused before any work, naming the variant.
    for (variants, wanted) in [
        ("bogus", "\"bogus\""),
        ("--neighbours 0", "--neighbours"),
        ("--spatial 99", "0..=32"),
        ("paper,--epochs 9", "--epochs is the same for every variant"),
    ] {
        let err = run_err(&mut ablate(&d, &sc, &out, variants));
        assert!(err.contains(wanted), "{variants}: {err}");
    }
    assert!(!out.join("runs").exists(), "nothing trained on refusal");

    let variants = "prev1,--neighbours 2 --spatial 3";
    let (stdout, _) = run_ok(&mut ablate(&d, &sc, &out, variants));
    let printed = json(&stdout);
    let file = json(&std::fs::read_to_string(out.join("ablation.json")).unwrap());
    assert_eq!(printed, file);
    let md = std::fs::read_to_string(out.join("ablation.md")).unwrap();
    println!("{md}");
    let rows = file["rows"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "none",
            "temporal-vote",
            "knn-vote",
            "rangenet-knn",
            "rangenet-knn-temporal",
            "paper",
            "prev1",
            "neighbours-2-spatial-3"
        ]
    );
    for r in rows {
        let name = r["name"].as_str().unwrap();
        assert!(
            md.contains(&format!("| {name} |")),
            "{name} not in ablation.md"
        );
        let iou = r["iou"].as_object().unwrap();
        assert_eq!(iou.len(), 19, "{name}");
        let vals: Vec<f64> = iou.values().map(|v| v.as_f64().unwrap()).collect();
        assert!(vals.iter().all(|v| (0.0..=1.0).contains(v)), "{name}");
        let mean = vals.iter().sum::<f64>() / 19.0;
        let miou = r["miou"].as_f64().unwrap();
        assert!(
            (miou - mean).abs() < 1e-12,
            "{name}: miou {miou} vs mean {mean}"
        );
        let ms = r["ms_per_frame"].as_f64().unwrap();
        if name == "none" {
            assert_eq!(ms, 0.0);
        } else {
            assert!(ms > 0.0, "{name}: {ms} ms");
        }
    }
    let row = |name: &str| rows.iter().find(|r| r["name"] == name).unwrap();

    // `none` is `p2net eval` of the raw scores' argmax.
    let raw = tmp.path().join("raw");
    run_ok(
        p2net()
            .args(["refine", "--dataset", s(&d), "--scores", s(&sc)])
            .args(["--sequences", "03", "--method", "none", "--out", s(&raw)]),
    );
    let e = eval_json(&d, &raw);
    assert_eq!(row("none")["miou"], e["miou"]);
    assert_eq!(row("none")["iou"], e["iou"]);

    // `paper` is a plain `p2net train --head direct --spatial 0` + `refine` + `eval`
    // with the same budget and seed: the same weights, bit for bit, and the
    // same metric.
    let plain = tmp.path().join("plain-run");
    run_ok(
        p2net()
            .args(["train", "--dataset", s(&d), "--scores", s(&sc)])
            .args(["--train", "00,01", "--val", "02", "--out", s(&plain)])
            .args(["--head", "direct", "--spatial", "0"])
            .args(BUDGET),
    );
    assert_eq!(
        std::fs::read(plain.join("best.safetensors")).unwrap(),
        std::fs::read(out.join("runs/paper/best.safetensors")).unwrap(),
        "the paper row's weights differ from a plain p2net train"
    );
    let refined = tmp.path().join("plain-refined");
    run_ok(
        p2net()
            .args(["refine", "--dataset", s(&d), "--scores", s(&sc)])
            .args([
                "--sequences",
                "03",
                "--model",
                s(&plain),
                "--out",
                s(&refined),
            ]),
    );
    let e = eval_json(&d, &refined);
    assert_eq!(row("paper")["miou"], e["miou"]);
    assert_eq!(row("paper")["iou"], e["iou"]);

    // The variants are recorded in their runs' config.json, and the
    // parameter counts follow from their feature widths.
    let config = |name: &str| {
        json(&std::fs::read_to_string(out.join("runs").join(name).join("config.json")).unwrap())
    };
    let paper_net = &config("paper")["net"];
    assert!(paper_net.get("neighbours").is_none() && paper_net.get("spatial").is_none());
    assert_eq!(config("prev1")["net"]["k"], 1);
    let v = config("neighbours-2-spatial-3");
    assert_eq!(
        (
            v["net"]["k"].as_u64(),
            v["net"]["neighbours"].as_u64(),
            v["net"]["spatial"].as_u64()
        ),
        (Some(2), Some(2), Some(3))
    );
    // q = 20: blocks of 25 columns, then r_t and 20 scores.
    assert_eq!(row("paper")["params"], params(&[2 * 25 + 21, 32, 32, 20]));
    assert_eq!(row("prev1")["params"], params(&[25 + 21, 32, 32, 20]));
    // A flag set without --head gets `p2net train`'s default, with
    // validation the pool-residual head: one weight per score group (7
    // neighbours and the point's own), then 20 corrections.
    assert_eq!(
        row("neighbours-2-spatial-3")["params"],
        params(&[(2 * 2 + 3) * 25 + 21, 32, 32, 2 * 2 + 3 + 1 + 20])
    );
    assert_eq!(row("temporal-vote")["params"], 0);
    assert_eq!(
        row("neighbours-2-spatial-3")["flags"],
        "--neighbours 2 --spatial 3"
    );
    let layout = |name: &str| {
        let r = row(name);
        (
            r["prev"].as_u64(),
            r["neighbours"].as_u64(),
            r["spatial"].as_u64(),
        )
    };
    assert_eq!(layout("paper"), (Some(2), Some(1), Some(0)));
    assert_eq!(layout("prev1"), (Some(1), Some(1), Some(0)));
    assert_eq!(
        layout("neighbours-2-spatial-3"),
        (Some(2), Some(2), Some(3))
    );
    assert_eq!(layout("knn-vote"), (None, None, None));
    // K = 1 and 2 with the paper's feature: the plot of mIoU against K.
    let png = std::fs::read(out.join("ablation-prev.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    assert!(md.contains("(ablation-prev.png)"), "{md}");

    // A rerun trains and refines nothing again and gives the same metric.
    let (again, stderr) = run_ok(&mut ablate(&d, &sc, &out, variants));
    // 5 baselines x (refine, eval) + 3 P²Net rows x (train, refine, eval).
    assert_eq!(
        stderr.matches("done before, skipped").count(),
        19,
        "{stderr}"
    );
    let again = json(&again);
    for (a, b) in again["rows"].as_array().unwrap().iter().zip(rows) {
        assert_eq!(
            (&a["name"], &a["miou"], &a["iou"]),
            (&b["name"], &b["miou"], &b["iou"])
        );
    }
    // A row whose steps were not recorded (as after a kill) runs again:
    // its training continues with --resume (nothing left to train) and
    // gives the same row.
    for step in ["train", "refine", "eval"] {
        std::fs::remove_file(out.join(format!(".done/{step}-prev1"))).unwrap();
    }
    let (again, stderr) = run_ok(&mut ablate(&d, &sc, &out, variants));
    assert_eq!(
        stderr.matches("done before, skipped").count(),
        16,
        "{stderr}"
    );
    assert!(
        stderr.lines().any(|l| l.contains("p2net train")
            && l.contains("runs/prev1")
            && l.ends_with("--resume")),
        "{stderr}"
    );
    let again = json(&again);
    assert_eq!(again["rows"][6]["name"], "prev1");
    assert_eq!(again["rows"][6]["miou"], row("prev1")["miou"]);
    // Other settings in the same --out are refused.
    let mut budget = BUDGET;
    budget[7] = "5"; // --seed
    let err = run_err(&mut ablate_with(&d, &sc, &out, variants, &budget));
    assert!(err.contains("other settings"), "{err}");

    // The variant run through the commands that read the run config:
    // bench times its own feature; calibrate and the int8 path work on it.
    let vrun = out.join("runs/neighbours-2-spatial-3");
    let (b, _) = run_ok(p2net().args([
        "bench",
        "--dataset",
        s(&d),
        "--sequence",
        "03",
        "--scores",
        s(&sc),
        "--frames",
        "2",
        "--model",
        s(&vrun),
        "--json",
    ]));
    let b = json(&b);
    assert_eq!(
        (
            b["prev"].as_u64(),
            b["neighbours"].as_u64(),
            b["spatial"].as_u64()
        ),
        (Some(2), Some(2), Some(3))
    );
    let err = run_err(p2net().args([
        "bench",
        "--dataset",
        s(&d),
        "--sequence",
        "03",
        "--model",
        s(&vrun),
        "--prev",
        "3",
    ]));
    assert!(err.contains("K = 2"), "{err}");
    run_ok(p2net().args([
        "calibrate",
        "--model",
        s(&vrun),
        "--dataset",
        s(&d),
        "--scores",
        s(&sc),
    ]));
    // int8 (every point through the network) labels as fp32's nearly
    // everywhere; with the calibrated skip rule it runs too.
    let int8 = tmp.path().join("int8");
    let refine_int8 = |dir: &Path, skip: &str| {
        let (r, _) = run_ok(p2net().args([
            "refine",
            "--dataset",
            s(&d),
            "--scores",
            s(&sc),
            "--sequences",
            "03",
            "--model",
            s(&vrun),
            "--out",
            s(dir),
            "--precision",
            "int8",
            "--skip",
            skip,
            "--json",
        ]));
        json(&r)
    };
    refine_int8(&int8, "off");
    let (mut same, mut all) = (0usize, 0usize);
    for f in 0..6 {
        let rel = format!("sequences/03/predictions/{f:06}.label");
        let a = std::fs::read(int8.join(&rel)).unwrap();
        let b = std::fs::read(out.join("refined/neighbours-2-spatial-3").join(&rel)).unwrap();
        assert_eq!(a.len(), b.len());
        same += a.chunks(4).zip(b.chunks(4)).filter(|(x, y)| x == y).count();
        all += a.len() / 4;
    }
    let agreement = same as f64 / all as f64;
    println!(
        "variant run, int8 labels equal to fp32's on {:.2} % of {all} points",
        100.0 * agreement
    );
    assert!(agreement > 0.97, "int8 agreement {agreement}");
    let r = refine_int8(&tmp.path().join("int8-skip"), "auto");
    let skipped = r["skipped_fraction"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&skipped), "{r}");
}

/// Files made by the binary of the commit before the feature variants
/// (`tests/data/pre-variants/README.md`): a run of that time
/// (`crates/models/tests/data/runs-0.1.0/p2net`, K = 2) refines to the same
/// labels and probabilities, and `p2net features` writes the same bytes.
#[test]
fn a_run_from_before_the_variants_refines_identically() {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pre-variants");
    let run = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/tests/data/runs-0.1.0/p2net");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("refined");
    run_ok(p2net().args([
        "refine",
        "--model",
        s(&run),
        "--dataset",
        s(&fx.join("data")),
        "--scores",
        s(&fx.join("scores")),
        "--sequences",
        "00",
        "--out",
        s(&out),
        "--method",
        "p2net",
        "--write-scores",
    ]));
    for f in 0..3 {
        for (sub, ext) in [("predictions", "label"), ("scores", "npy")] {
            let rel = format!("sequences/00/{sub}/{f:06}.{ext}");
            assert_eq!(
                std::fs::read(out.join(&rel)).unwrap(),
                std::fs::read(fx.join("expected").join(&rel)).unwrap(),
                "{rel} differs from the file written before the variants"
            );
        }
    }
    let fnv = |bytes: &[u8]| {
        bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| {
            (h ^ b as u64).wrapping_mul(0x100000001b3)
        })
    };
    let hashes = std::fs::read_to_string(fx.join("expected/features.fnv1a64")).unwrap();
    let want: Vec<&str> = hashes
        .lines()
        .map(|l| l.split(' ').next().unwrap())
        .collect();
    for ((frame, prev), want) in [(2, 2), (0, 3)].into_iter().zip(want) {
        let f = tmp.path().join(format!("f{frame}.npy"));
        run_ok(p2net().args([
            "features",
            "--dataset",
            s(&fx.join("data")),
            "--scores",
            s(&fx.join("scores")),
            "--sequence",
            "00",
            "--frame",
            &frame.to_string(),
            "--prev",
            &prev.to_string(),
            "--out",
            s(&f),
        ]));
        let got = format!("{:016x}", fnv(&std::fs::read(&f).unwrap()));
        assert_eq!(got, want, "features of frame {frame}, K = {prev}");
    }
}
