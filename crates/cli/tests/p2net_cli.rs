//! `p2net train` + `p2net refine` end to end on simulated sequences with a
//! deliberately inconsistent single-frame segmenter: the refined mIoU must
//! beat the segmenter's own argmax; resume and the official metric on the
//! written predictions; refusals of bad runs.

use std::path::Path;
use std::process::Command;

use p2net_kitti::{Dataset, LabelConfig, ScoreDtype, Scores, semantic_id, write_scores};
use p2net_refiner::{Method, Refiner, RefinerOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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

/// A noisy single-frame segmenter: every point independently (so the
/// errors differ from frame to frame) gets a wrong top class with
/// probability 0.4; the true class keeps a weaker, noisy share.
fn write_noisy_scores(dataset: &Path, scores: &Path, seqs: &[&str], seed: u64) {
    let config = LabelConfig::semantic_kitti();
    let q = config.num_classes();
    let map = config.raw_to_train();
    let ds = Dataset::open(dataset).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for id in seqs {
        let seq = ds.sequence(id).unwrap();
        for &f in &seq.frames {
            let n = seq.read_scan(f).unwrap().len();
            let labels = seq.read_labels(f, n).unwrap();
            let mut data = Vec::with_capacity(n * q);
            for l in labels {
                let gt = map.get(semantic_id(l)).unwrap_or(0) as usize;
                let top = if gt == 0 || rng.random_bool(0.4) {
                    rng.random_range(1..q)
                } else {
                    gt
                };
                let mut row: Vec<f32> = (0..q)
                    .map(|_| rng.random_range(0.0..0.3) / q as f32)
                    .collect();
                row[top] += 0.5;
                if gt != 0 {
                    row[gt] += 0.2 * rng.random_range(0.0f32..1.0);
                }
                let s: f32 = row.iter().sum();
                data.extend(row.iter().map(|v| v / s));
            }
            let path = scores
                .join("sequences")
                .join(id)
                .join("scores")
                .join(format!("{f:06}.npy"));
            write_scores(&path, &Scores::new(n, q, data), ScoreDtype::F16).unwrap();
        }
    }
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
    assert!(text.contains(&format!("{:.6}", refined)[..6]), "{text}");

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
