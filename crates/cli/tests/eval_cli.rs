//! `p2net eval` against an independent implementation of the official
//! metric (numpy, `reference/evaluate_semantics_ref.py`) on random cases,
//! and its refusals of bad input.

#[path = "reference/official.rs"]
mod official;

use std::path::PathBuf;
use std::process::Command;

use official::official_metric;

use p2net_kitti::{LabelConfig, Scan, write_labels, write_scan};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn p2net() -> Command {
    Command::new(env!("CARGO_BIN_EXE_p2net"))
}

/// A raw id drawn from the cases that matter to the metric: valid classes
/// (only those in `present`), moving-* aliases, ignored ids (0, 1, 52, 99),
/// unknown ids below 359; instance bits set at random.
fn random_raw(rng: &mut ChaCha8Rng, present: &[u32]) -> u32 {
    let moving = [252, 253, 254, 255, 256, 257, 258, 259];
    let ignored = [0, 1, 52, 99];
    let id = match rng.random_range(0..10) {
        0 => moving[rng.random_range(0..moving.len())],
        1 => ignored[rng.random_range(0..ignored.len())],
        2 => rng.random_range(0..359),
        _ => present[rng.random_range(0..present.len())],
    };
    let instance = if rng.random_bool(0.3) {
        rng.random_range(1..1000u32)
    } else {
        0
    };
    id | (instance << 16)
}

struct Case {
    _dir: tempfile::TempDir,
    dataset: PathBuf,
    predictions: PathBuf,
    sequences: String,
}

fn random_case(seed: u64) -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("data");
    let predictions = dir.path().join("pred");
    let config = LabelConfig::semantic_kitti();
    // Some classes are absent from the ground truth of this case.
    let all: Vec<u32> = (1..config.num_classes())
        .map(|c| config.train_to_raw(c))
        .collect();
    let present: Vec<u32> = all
        .iter()
        .copied()
        .filter(|_| rng.random_bool(0.6))
        .collect();
    let present = if present.is_empty() {
        vec![10]
    } else {
        present
    };
    let seqs = ["04", "05"];
    for seq in seqs {
        let frames = rng.random_range(1..4);
        for f in 0..frames {
            let n = rng.random_range(1..400);
            let scan = Scan {
                xyz: (0..n)
                    .map(|_| [rng.random(), rng.random(), rng.random()])
                    .collect(),
                remission: (0..n).map(|_| rng.random()).collect(),
            };
            let name = format!("{f:06}");
            write_scan(
                &dataset.join(format!("sequences/{seq}/velodyne/{name}.bin")),
                &scan,
            )
            .unwrap();
            let gt: Vec<u32> = (0..n).map(|_| random_raw(&mut rng, &present)).collect();
            // Predictions: often right, sometimes an alias or anything.
            let pred: Vec<u32> = gt
                .iter()
                .map(|g| {
                    if rng.random_bool(0.5) {
                        *g
                    } else {
                        random_raw(&mut rng, &all)
                    }
                })
                .collect();
            write_labels(
                &dataset.join(format!("sequences/{seq}/labels/{name}.label")),
                &gt,
            )
            .unwrap();
            write_labels(
                &predictions.join(format!("sequences/{seq}/predictions/{name}.label")),
                &pred,
            )
            .unwrap();
        }
    }
    Case {
        _dir: dir,
        dataset,
        predictions,
        sequences: seqs.join(","),
    }
}

fn eval_json(case: &Case) -> serde_json::Value {
    let out = p2net()
        .args([
            "eval",
            "--json",
            "--sequences",
            &case.sequences,
            "--dataset",
        ])
        .arg(&case.dataset)
        .arg("--predictions")
        .arg(&case.predictions)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn reference_json(case: &Case) -> Option<serde_json::Value> {
    official_metric(&case.dataset, &case.predictions, &case.sequences)
}

#[test]
fn eval_matches_the_official_metric_on_random_cases() {
    let mut compared = 0;
    for seed in 0..12u64 {
        println!("seed {seed}");
        let case = random_case(seed);
        let ours = eval_json(&case);
        let Some(reference) = reference_json(&case) else {
            continue;
        };
        let close = |a: &serde_json::Value, b: &serde_json::Value, what: &str| {
            let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            assert!(
                (a - b).abs() < 1e-9,
                "seed {seed} {what}: ours {a} official {b}"
            );
        };
        close(&ours["miou"], &reference["miou"], "miou");
        close(&ours["acc"], &reference["acc"], "acc");
        let ref_iou = reference["iou"].as_object().unwrap();
        assert_eq!(ours["iou"].as_object().unwrap().len(), ref_iou.len());
        for (name, v) in ref_iou {
            close(&ours["iou"][name], v, name);
        }
        compared += 1;
    }
    println!("compared {compared} cases with the numpy reference");
}

#[test]
fn json_has_the_documented_fields() {
    let case = random_case(100);
    let v = eval_json(&case);
    assert_eq!(v["iou"].as_object().unwrap().len(), 19);
    assert!(v["iou"]["car"].is_f64() && v["iou"]["traffic-sign"].is_f64());
    let frames = v["frames"].as_u64().unwrap();
    assert!(frames >= 2);
    let miou = v["miou"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&miou));
}

fn eval_err(case: &Case) -> String {
    let out = p2net()
        .args(["eval", "--sequences", &case.sequences, "--dataset"])
        .arg(&case.dataset)
        .arg("--predictions")
        .arg(&case.predictions)
        .output()
        .unwrap();
    assert!(!out.status.success(), "bad input accepted");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!err.contains("panicked"), "{err}");
    err
}

#[test]
fn a_prediction_with_the_wrong_point_count_is_refused_by_name() {
    let case = random_case(7);
    let path = case
        .predictions
        .join("sequences/05/predictions/000000.label");
    let mut labels = p2net_kitti::read_labels(&path, None).unwrap();
    labels.push(10);
    write_labels(&path, &labels).unwrap();
    let err = eval_err(&case);
    assert!(
        err.contains("05/predictions/000000.label") && err.contains("points"),
        "{err}"
    );
}

#[test]
fn missing_and_extra_predictions_are_refused_by_name() {
    let case = random_case(8);
    let path = case
        .predictions
        .join("sequences/04/predictions/000000.label");
    std::fs::rename(&path, path.with_file_name("000042.label")).unwrap();
    let err = eval_err(&case);
    assert!(
        err.contains("04/predictions/000000.label") && err.contains("missing"),
        "{err}"
    );
    std::fs::copy(path.with_file_name("000042.label"), &path).unwrap();
    let err = eval_err(&case);
    assert!(
        err.contains("000042.label") && err.contains("no ground truth"),
        "{err}"
    );
}

#[test]
fn a_raw_id_past_the_lookup_table_is_refused() {
    let case = random_case(9);
    let path = case
        .predictions
        .join("sequences/04/predictions/000000.label");
    let mut labels = p2net_kitti::read_labels(&path, None).unwrap();
    labels[0] = 359;
    write_labels(&path, &labels).unwrap();
    let err = eval_err(&case);
    assert!(err.contains("000000.label") && err.contains("359"), "{err}");
}

#[test]
fn a_missing_sequence_is_refused() {
    let mut case = random_case(10);
    case.sequences = "04,07".into();
    let err = eval_err(&case);
    assert!(err.contains("sequence 07 does not exist"), "{err}");
}

#[test]
fn the_table_shows_miou_and_classes_in_percent() {
    let case = random_case(11);
    let out = p2net()
        .args(["eval", "--sequences", &case.sequences, "--dataset"])
        .arg(&case.dataset)
        .arg("--predictions")
        .arg(&case.predictions)
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let v = eval_json(&case);
    let miou = format!("{:.3} %", 100.0 * v["miou"].as_f64().unwrap());
    assert!(
        text.contains("| mIoU |") && text.contains("traffic-sign") && text.contains(&miou),
        "{text}"
    );
    assert!(text.contains("predicted as an ignored class"), "{text}");
}
