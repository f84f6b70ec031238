//! `p2net train` + `p2net refine` end to end on simulated sequences with a
//! deliberately inconsistent single-frame segmenter: the refined mIoU must
//! beat the segmenter's own argmax; resume and the official metric on the
//! written predictions; refusals of bad runs.

use std::path::Path;
use std::process::Command;

use p2net_kitti::{Dataset, LabelConfig, ScoreDtype, Scores, write_scores};
use p2net_refiner::{Method, Refiner, RefinerOptions};

mod support;
use support::write_noisy_scores;

// The online example, run here against the CLI's files.
#[path = "../../refiner/examples/online.rs"]
mod online;

fn p2net() -> Command {
    Command::new(env!("CARGO_BIN_EXE_p2net"))
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run p2net");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{cmd:?} failed:\n{stdout}\n{stderr}");
    stdout
}

fn run_err(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run p2net");
    assert!(!out.status.success(), "{cmd:?} should have failed");
    String::from_utf8_lossy(&out.stderr).to_string()
}

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("bad JSON {e}: {s}"))
}

fn refine_miou(d: &Path, s: &Path, run: &Path, out: &Path, method: &str) -> f64 {
    let v = json(&run_ok(p2net().args([
        "refine",
        "--dataset",
        d.to_str().unwrap(),
        "--scores",
        s.to_str().unwrap(),
        "--model",
        run.to_str().unwrap(),
        "--sequences",
        "03",
        "--out",
        out.to_str().unwrap(),
        "--method",
        method,
        "--json",
    ])));
    println!("refine {method}: {v}");
    v["miou"].as_f64().unwrap()
}

#[test]
fn train_resume_refine_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("data");
    let s = tmp.path().join("scores");
    let run = tmp.path().join("run");
    run_ok(p2net().args([
        "simulate",
        "--out",
        d.to_str().unwrap(),
        "--sequences",
        "00-03",
        "--frames",
        "8",
        "--beams",
        "16",
        "--azimuth-steps",
        "512",
        "--seed",
        "3",
    ]));
    write_noisy_scores(&d, &s, &["00", "01", "02", "03"], 9);

    let train = |epochs: &str, resume: bool| {
        let mut cmd = p2net();
        cmd.args([
            "train",
            "--dataset",
            d.to_str().unwrap(),
            "--scores",
            s.to_str().unwrap(),
            "--train",
            "00,01",
            "--val",
            "02",
            "--out",
            run.to_str().unwrap(),
            "--epochs",
            epochs,
            "--points",
            "4000",
            "--hidden",
            "64,128,64",
            "--lr",
            "0.005",
            "--seed",
            "1",
            "--json",
        ]);
        if resume {
            cmd.arg("--resume");
        }
        cmd
    };
    let v = json(&run_ok(&mut train("3", false)));
    assert_eq!(v["reports"].as_array().unwrap().len(), 3);
    // A second fresh run into the same directory is refused.
    let err = run_err(&mut train("3", false));
    assert!(err.contains("--resume"), "{err}");
    // Resume: epochs 3.. only.
    let v = json(&run_ok(&mut train("8", true)));
    assert_eq!(v["start_epoch"], 3);
    assert_eq!(v["reports"].as_array().unwrap().len(), 5);
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 8, "{csv}");
    let config = json(&std::fs::read_to_string(run.join("config.json")).unwrap());
    assert_eq!(
        config["label_config_fingerprint"],
        LabelConfig::semantic_kitti().fingerprint()
    );
    assert_eq!(config["train_sequences"], serde_json::json!(["00", "01"]));
    assert!(run.join("best.safetensors").is_file() && run.join("last.safetensors").is_file());

    let none = refine_miou(&d, &s, &run, &tmp.path().join("none"), "none");
    let vote = refine_miou(&d, &s, &run, &tmp.path().join("vote"), "temporal-vote");
    let knn = refine_miou(&d, &s, &run, &tmp.path().join("knn"), "knn-vote");
    let out = tmp.path().join("p2net");
    let refined = refine_miou(&d, &s, &run, &out, "p2net");
    println!(
        "sequence 03 mIoU: segmenter {none:.4}, knn-vote {knn:.4}, temporal-vote {vote:.4}, P²Net {refined:.4}"
    );
    assert!(refined > none + 0.03, "P²Net {refined} vs segmenter {none}");
    assert!(refined > vote, "P²Net {refined} vs temporal-vote {vote}");

    fast_path(&d, &s, &run, &out, tmp.path());

    // The online Refiner fed one frame at a time gives `p2net refine`'s
    // labels bit for bit, for every method.
    for (method, dir) in [
        (Method::None, "none"),
        (Method::TemporalVote, "vote"),
        (Method::KnnVote, "knn"),
        (Method::P2net, "p2net"),
    ] {
        let options = RefinerOptions {
            method,
            ..RefinerOptions::default()
        };
        let mut r = Refiner::load(Some(&run), options).unwrap();
        let (frames, points) =
            online::check_sequence(&mut r, &d, &s, &tmp.path().join(dir), "03").unwrap();
        assert_eq!(frames, 8, "{method}");
        println!("{method}: online labels equal the CLI's on {points} points");
    }

    // --shard I/N: shard 1 of 2 of 01,02,03 is 02 alone.
    let sharded = tmp.path().join("sharded");
    run_ok(p2net().args([
        "refine",
        "--dataset",
        d.to_str().unwrap(),
        "--scores",
        s.to_str().unwrap(),
        "--sequences",
        "01-03",
        "--shard",
        "1/2",
        "--method",
        "none",
        "--out",
        sharded.to_str().unwrap(),
    ]));
    let written: Vec<String> = std::fs::read_dir(sharded.join("sequences"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    assert_eq!(written, ["02"]);
    let err = run_err(p2net().args([
        "refine",
        "--dataset",
        "x",
        "--scores",
        "y",
        "--sequences",
        "01",
        "--shard",
        "2/2",
        "--out",
        "z",
    ]));
    assert!(err.contains("--shard") && err.contains("I/N"), "{err}");

    // The official metric accepts the written predictions and agrees.
    let e = json(&run_ok(p2net().args([
        "eval",
        "--dataset",
        d.to_str().unwrap(),
        "--predictions",
        out.to_str().unwrap(),
        "--sequences",
        "03",
        "--json",
    ])));
    let text = e.to_string();
    assert!(text.contains(&format!("{refined:.6}")[..6]), "{text}");

    // Refusals: p2net without a model; a label config of another q.
    let err = run_err(p2net().args([
        "refine",
        "--dataset",
        d.to_str().unwrap(),
        "--scores",
        s.to_str().unwrap(),
        "--sequences",
        "03",
        "--out",
        tmp.path().join("x").to_str().unwrap(),
    ]));
    assert!(err.contains("--model"), "{err}");
    // A model trained under another label config is refused before any work.
    let yaml = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/semantic-kitti.yaml"),
    )
    .unwrap()
    .replace("10: \"car\"", "10: \"automobile\"");
    let other = tmp.path().join("other.yaml");
    std::fs::write(&other, yaml).unwrap();
    let err = run_err(p2net().args([
        "refine",
        "--dataset",
        d.to_str().unwrap(),
        "--scores",
        s.to_str().unwrap(),
        "--model",
        run.to_str().unwrap(),
        "--sequences",
        "03",
        "--out",
        tmp.path().join("y").to_str().unwrap(),
        "--config",
        other.to_str().unwrap(),
    ]));
    assert!(
        err.contains("fingerprint") && err.contains("config.json"),
        "{err}"
    );
    assert!(!tmp.path().join("y").exists());

    let refine_err = |out: &str| {
        run_err(p2net().args([
            "refine",
            "--dataset",
            d.to_str().unwrap(),
            "--scores",
            s.to_str().unwrap(),
            "--model",
            run.to_str().unwrap(),
            "--sequences",
            "03",
            "--out",
            tmp.path().join(out).to_str().unwrap(),
        ]))
    };
    // Scores of another q, named by file, before any work.
    let first = s.join("sequences/03/scores/000000.npy");
    let n = Dataset::open(&d)
        .unwrap()
        .sequence("03")
        .unwrap()
        .read_scan(0)
        .unwrap()
        .len();
    write_scores(
        &first,
        &Scores::new(n, 5, vec![0.2; n * 5]),
        ScoreDtype::F32,
    )
    .unwrap();
    let err = refine_err("z");
    assert!(
        err.contains("000000.npy") && err.contains("classes"),
        "{err}"
    );
    assert!(!tmp.path().join("z").exists());
    // A sequence without poses.
    std::fs::remove_file(d.join("sequences/03/poses.txt")).unwrap();
    let err = refine_err("w");
    assert!(err.contains("poses"), "{err}");
    assert!(!tmp.path().join("w").exists());
}

/// Predictions (raw ids) of sequence 03 under `out`.
fn predictions(out: &Path) -> Vec<u32> {
    let dir = out.join("sequences/03/predictions");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .iter()
        .flat_map(|f| p2net_kitti::read_labels(f, None).unwrap())
        .collect()
}

/// `p2net calibrate`, then refine and bench at reduced precision with the
/// skip rule, against the fp32 predictions in `fp32_out`.
fn fast_path(d: &Path, s: &Path, run: &Path, fp32_out: &Path, tmp: &Path) {
    let refine = |out: &Path, precision: &str, skip: &str, no_amx: bool| {
        let mut cmd = p2net();
        cmd.args([
            "refine",
            "--dataset",
            d.to_str().unwrap(),
            "--scores",
            s.to_str().unwrap(),
            "--model",
            run.to_str().unwrap(),
            "--sequences",
            "03",
            "--out",
            out.to_str().unwrap(),
            "--precision",
            precision,
            "--skip",
            skip,
            "--json",
        ]);
        if no_amx {
            // The scalar tier: the portable kernel, as on a CPU without
            // AMX, AVX-512 or AVX2.
            cmd.env("P2NET_CPU", "scalar");
        }
        cmd
    };
    // int8 before calibration: a clear error; auto falls back and runs.
    let err = run_err(&mut refine(&tmp.join("i8x"), "int8", "off", false));
    assert!(err.contains("p2net calibrate"), "{err}");
    assert!(!tmp.join("i8x").exists());
    let v = json(&run_ok(&mut refine(
        &tmp.join("auto0"),
        "auto",
        "auto",
        false,
    )));
    assert!(!v["precision"].as_str().unwrap().starts_with("int8"), "{v}");
    assert_eq!(v["skipped_fraction"], 0.0);

    // Calibrate on the run's validation sequence (02).
    let cal = json(&run_ok(p2net().args([
        "calibrate",
        "--model",
        run.to_str().unwrap(),
        "--dataset",
        d.to_str().unwrap(),
        "--scores",
        s.to_str().unwrap(),
        "--json",
    ])));
    assert_eq!(cal["sequences"], serde_json::json!(["02"]));
    assert_eq!(cal["ranges"]["max"].as_array().unwrap().len(), 3);
    let trials = cal["skip"]["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 40);
    let full = cal["skip"]["full_miou"].as_f64().unwrap();
    if let Some(rule) = cal["skip"]["rule"].as_object() {
        // The chosen rule keeps validation mIoU within 0.1 points and
        // skips the most among those that do.
        let chosen = trials
            .iter()
            .find(|t| t["rule"].as_object() == Some(rule))
            .unwrap();
        assert!(chosen["miou"].as_f64().unwrap() >= full - 0.001);
        assert!(chosen["agreement"].as_f64().unwrap() >= 0.998);
        for t in trials {
            if t["miou"].as_f64().unwrap() >= full - 0.001
                && t["agreement"].as_f64().unwrap() >= 0.998
            {
                assert!(t["skipped"].as_f64() <= chosen["skipped"].as_f64());
            }
        }
    }
    println!(
        "calibration: full mIoU {full}, rule {}",
        cal["skip"]["rule"]
    );

    let fp32 = predictions(fp32_out);
    let agreement = |other: &[u32]| {
        assert_eq!(other.len(), fp32.len());
        let same = other.iter().zip(&fp32).filter(|(a, b)| a == b).count();
        same as f64 / fp32.len() as f64
    };
    for precision in ["bf16", "int8"] {
        let out = tmp.join(format!("{precision}-all"));
        let v = json(&run_ok(&mut refine(&out, precision, "off", false)));
        let a = agreement(&predictions(&out));
        println!(
            "{}: labels equal fp32 on {a:.5} of points, mIoU {}",
            v["precision"], v["miou"]
        );
        assert!(a >= 0.99, "{precision}: {a}");
    }
    // The portable kernel (the scalar tier) gives int8's labels bit for
    // bit, whatever tier made them; auto there is fp32's.
    let slow = tmp.join("int8-portable");
    let v = json(&run_ok(&mut refine(&slow, "int8", "off", true)));
    assert!(v["precision"].as_str().unwrap().contains("portable"), "{v}");
    assert_eq!(predictions(&slow), predictions(&tmp.join("int8-all")));
    let auto_slow = tmp.join("auto-no-amx");
    let v = json(&run_ok(&mut refine(&auto_slow, "auto", "off", true)));
    assert_eq!(v["precision"], "fp32");
    assert_eq!(predictions(&auto_slow), fp32);

    // Everything at once.
    let fast = tmp.join("fast");
    let v = json(&run_ok(&mut refine(&fast, "auto", "auto", false)));
    let skipped = v["skipped_fraction"].as_f64().unwrap();
    println!(
        "auto/auto: {}, skipped {skipped}, mIoU {}",
        v["precision"], v["miou"]
    );
    assert!(agreement(&predictions(&fast)) >= 0.97);

    let b = json(&run_ok(p2net().args([
        "bench",
        "--dataset",
        d.to_str().unwrap(),
        "--sequence",
        "03",
        "--scores",
        s.to_str().unwrap(),
        "--model",
        run.to_str().unwrap(),
        "--frames",
        "4",
        "--precision",
        "int8",
        "--skip",
        "auto",
        "--json",
    ])));
    let stages = &b["stages_ms"];
    for key in ["p2net", "p2net_fast", "refine_total", "refine_total_fp32"] {
        assert!(stages[key].as_f64().unwrap() > 0.0, "{key}: {b}");
    }
    assert!(stages["refine_total"].as_f64() >= stages["p2net_fast"].as_f64());
    // With a skip rule the fast stage decides the skipped points first and
    // builds the other rows itself: its parts are reported, within it.
    let parts = &b["fast"]["parts_ms"];
    if b["fast"]["skip_rule"].is_null() {
        assert!(parts.is_null(), "{b}");
    } else {
        // Each part is within the stage on every frame, so its median is
        // within the stage's median. Medians do not add up (a sum of medians
        // exceeded the median of the sums by 0.3 % in one CI run), so their
        // sum gets slack: it catches a part timed outside the stage or
        // counted twice, not noise.
        let fast = stages["p2net_fast"].as_f64().unwrap();
        let mut sum = 0.0;
        for key in ["skip_rule", "neighbours", "features", "network"] {
            let part = parts[key].as_f64().unwrap();
            assert!(part <= fast + 1e-6, "{key}: {b}");
            sum += part;
        }
        assert!(sum <= 1.2 * fast, "{b}");
    }
    let a = b["fast"]["agreement"].as_f64().unwrap();
    assert!((0.97..=1.0).contains(&a), "{b}");
    assert!(b["fast"]["precision"].as_str().unwrap().starts_with("int8"));

    // Calibration made for other weights is refused, naming the file.
    let path = run.join("calibration.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let stale = json(&text);
    let mut stale = stale.as_object().unwrap().clone();
    stale.insert("weights_checksum".into(), "0000000000000000".into());
    std::fs::write(&path, serde_json::to_string(&stale).unwrap()).unwrap();
    let err = run_err(&mut refine(&tmp.join("stale"), "int8", "off", false));
    assert!(
        err.contains("calibration.json") && err.contains("calibrate"),
        "{err}"
    );
    std::fs::write(&path, text).unwrap();

    // Calibrated on 03 itself, the recorded agreements are those of
    // refining 03: int8 on every point, and int8 with the chosen rule.
    let cal = json(&run_ok(p2net().args([
        "calibrate",
        "--model",
        run.to_str().unwrap(),
        "--dataset",
        d.to_str().unwrap(),
        "--scores",
        s.to_str().unwrap(),
        "--sequences",
        "03",
        "--json",
    ])));
    let out = tmp.join("int8-cal03");
    run_ok(&mut refine(&out, "int8", "off", false));
    let (refined, recorded) = (
        agreement(&predictions(&out)),
        cal["int8_agreement"].as_f64().unwrap(),
    );
    assert!(
        (refined - recorded).abs() < 1e-12,
        "int8 on 03: {refined} of labels as fp32, calibration says {recorded}"
    );
    assert_eq!(
        cal["int8_activation_max"].as_u64(),
        Some(p2net_models::ACTIVATION_MAX as u64),
        "the agreement's int8 activations are recorded"
    );
    if let Some(rule) = cal["skip"]["rule"].as_object() {
        let chosen = cal["skip"]["trials"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["rule"].as_object() == Some(rule))
            .unwrap();
        let out = tmp.join("int8-skip-cal03");
        run_ok(&mut refine(&out, "int8", "auto", false));
        let refined = agreement(&predictions(&out));
        let recorded = chosen["agreement"].as_f64().unwrap();
        assert!(
            (refined - recorded).abs() < 1e-12,
            "int8 with {rule:?} on 03: {refined} vs calibration's {recorded}"
        );
    }
    println!(
        "calibrated on 03: int8 keeps {recorded} of fp32's labels, rule {}",
        cal["skip"]["rule"]
    );
}

/// Sequence 00 of three small simulated frames under `root/data`, with the
/// noisy segmenter's scores under `root/scores`.
fn tiny_noisy_sequence(root: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let d = root.join("data");
    let s = root.join("scores");
    run_ok(p2net().args([
        "simulate",
        "--out",
        d.to_str().unwrap(),
        "--sequences",
        "00",
        "--frames",
        "3",
        "--beams",
        "8",
        "--azimuth-steps",
        "256",
    ]));
    write_noisy_scores(&d, &s, &["00"], 2);
    (d, s)
}

/// Regression: a run without validation sequences printed "val mIoU NaN %"
/// per epoch and "best validation mIoU NaN %" at the end.
#[test]
fn training_without_validation_says_so_instead_of_nan() {
    let tmp = tempfile::tempdir().unwrap();
    let (d, s) = tiny_noisy_sequence(tmp.path());
    let out = p2net()
        .args([
            "train",
            "--dataset",
            d.to_str().unwrap(),
            "--scores",
            s.to_str().unwrap(),
        ])
        .args([
            "--train", "00", "--val", "", "--epochs", "1", "--points", "500",
        ])
        .args([
            "--hidden",
            "16",
            "--out",
            tmp.path().join("run").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("no validation"), "{text}");
    assert!(!text.contains("NaN"), "{text}");
}

/// `--class-weights inverse-sqrt` records in config.json one weight per
/// train id, computed here again from the label files: 1 / sqrt(share)
/// for the classes present, mean 1 over the training points, 1 for the
/// rest. Resuming without the flag is refused (other training settings).
#[test]
fn class_weights_follow_the_training_labels() {
    let tmp = tempfile::tempdir().unwrap();
    let (d, s) = tiny_noisy_sequence(tmp.path());
    let run = tmp.path().join("run");
    let train = |extra: &[&str]| {
        let mut cmd = p2net();
        cmd.args([
            "train",
            "--dataset",
            d.to_str().unwrap(),
            "--scores",
            s.to_str().unwrap(),
            "--train",
            "00",
            "--val",
            "",
            "--epochs",
            "1",
            "--points",
            "500",
            "--hidden",
            "16",
            "--out",
            run.to_str().unwrap(),
        ])
        .args(extra);
        cmd
    };
    run_ok(&mut train(&["--class-weights", "inverse-sqrt"]));
    let config = json(&std::fs::read_to_string(run.join("config.json")).unwrap());
    let got: Vec<f64> = config["train"]["class_weights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let labels = LabelConfig::semantic_kitti();
    let map = labels.raw_to_train();
    let mut counts = vec![0f64; labels.num_classes()];
    let dir = d.join("sequences/00/labels");
    for entry in std::fs::read_dir(&dir).unwrap() {
        for raw in p2net_kitti::read_labels(&entry.unwrap().path(), None).unwrap() {
            counts[map.get(p2net_kitti::semantic_id(raw)).unwrap_or(0) as usize] += 1.0;
        }
    }
    let total: f64 = counts[1..].iter().sum();
    let raw: Vec<f64> = (0..counts.len())
        .map(|c| {
            if c > 0 && counts[c] > 0.0 {
                (total / counts[c]).sqrt()
            } else {
                0.0
            }
        })
        .collect();
    let mean = counts.iter().zip(&raw).map(|(n, w)| n * w).sum::<f64>() / total;
    assert_eq!(got.len(), counts.len());
    let present = raw.iter().filter(|&&w| w > 0.0).count();
    assert!(present >= 3, "{present} classes in the simulated labels");
    for (c, (&g, &w)) in got.iter().zip(&raw).enumerate() {
        let want = if w > 0.0 { w / mean } else { 1.0 };
        assert!((g - want).abs() <= 1e-5 * want, "class {c}: {g} vs {want}");
    }
    let err = run_err(&mut train(&["--resume"]));
    assert!(err.contains("training settings"), "{err}");
}

/// `--head auto` (the default): the pool plus a correction with validation
/// sequences, whose chosen weight (0, 0.5 or 1) is in `best.safetensors`
/// (refining the validation sequence with it gives the best validation
/// mIoU again); the pool alone without validation.
#[test]
fn the_default_head_weighs_its_correction_on_validation() {
    let tmp = tempfile::tempdir().unwrap();
    let (d, s) = tiny_noisy_sequence(tmp.path());
    let train = |val: &str, run: &Path| {
        json(&run_ok(p2net().args([
            "train",
            "--dataset",
            d.to_str().unwrap(),
            "--scores",
            s.to_str().unwrap(),
            "--train",
            "00",
            "--val",
            val,
            "--epochs",
            "2",
            "--points",
            "2000",
            "--hidden",
            "16",
            "--json",
            "--out",
            run.to_str().unwrap(),
        ])))
    };
    let run = tmp.path().join("validated");
    let v = train("00", &run);
    assert_eq!(v["head"], "pool-residual", "{v}");
    let weight = v["correction_weight"].as_f64().unwrap();
    assert!([0.0, 0.5, 1.0].contains(&weight), "{v}");
    let best = v["best_val_miou"].as_f64().unwrap();
    let refined = json(&run_ok(p2net().args([
        "refine",
        "--dataset",
        d.to_str().unwrap(),
        "--scores",
        s.to_str().unwrap(),
        "--model",
        run.to_str().unwrap(),
        "--sequences",
        "00",
        "--out",
        tmp.path().join("refined").to_str().unwrap(),
        "--json",
    ])));
    let miou = refined["miou"].as_f64().unwrap();
    assert!(
        (miou - best).abs() < 1e-9,
        "refined {miou} vs validated {best}, weight {weight}"
    );

    let v = train("", &tmp.path().join("unvalidated"));
    assert_eq!(v["head"], "pool", "{v}");
    assert_eq!(v["correction_weight"], serde_json::Value::Null, "{v}");
}

/// One rule for raw label ids everywhere, the official one: `p2net refine`
/// (its printed mIoU), `p2net eval` and `p2net calibrate`'s ground truth
/// all refuse an id beyond the label config's table, naming the file, and
/// agree on a frame whose unknown ids are below it (counted as unlabeled).
#[test]
fn refine_and_eval_read_raw_label_ids_by_one_rule() {
    let tmp = tempfile::tempdir().unwrap();
    let (d, s) = tiny_noisy_sequence(tmp.path());
    let label = d.join("sequences/00/labels/000001.label");
    let mut labels = p2net_kitti::read_labels(&label, None).unwrap();
    let refine = |out: &str| {
        let mut cmd = p2net();
        cmd.args(["refine", "--dataset", d.to_str().unwrap()])
            .args(["--scores", s.to_str().unwrap(), "--sequences", "00"])
            .args(["--method", "none", "--json", "--out"])
            .arg(tmp.path().join(out));
        cmd
    };
    let eval = |out: &str| {
        let mut cmd = p2net();
        cmd.args([
            "eval",
            "--dataset",
            d.to_str().unwrap(),
            "--sequences",
            "00",
        ])
        .args(["--json", "--predictions"])
        .arg(tmp.path().join(out));
        cmd
    };
    // Below the table (359 ids), unknown to the config: unlabeled in both.
    labels[0] = 300;
    p2net_kitti::write_labels(&label, &labels).unwrap();
    let refined = json(&run_ok(&mut refine("below")));
    let evaluated = json(&run_ok(&mut eval("below")));
    assert_eq!(
        refined["miou"], evaluated["miou"],
        "{refined} vs {evaluated}"
    );
    // Beyond it: refused by both, naming the label file.
    labels[0] = 5000;
    p2net_kitti::write_labels(&label, &labels).unwrap();
    let err = run_err(&mut refine("beyond"));
    assert!(
        err.contains("000001.label") && err.contains("5000"),
        "{err}"
    );
    let err = run_err(&mut eval("below"));
    assert!(
        err.contains("000001.label") && err.contains("5000"),
        "{err}"
    );
}
