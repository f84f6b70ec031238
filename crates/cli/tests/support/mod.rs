//! Helpers shared by the CLI tests.
#![allow(dead_code)]

use std::path::Path;
use std::process::Command;

use p2net_kitti::{Dataset, LabelConfig, ScoreDtype, Scores, semantic_id, write_scores};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The binary under test.
pub fn p2net() -> Command {
    Command::new(env!("CARGO_BIN_EXE_p2net"))
}

/// Runs `cmd`, which must succeed: (stdout, stderr).
pub fn run_ok(cmd: &mut Command) -> (String, String) {
    let out = cmd.output().expect("run p2net");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{cmd:?} failed:\n{stdout}\n{stderr}");
    (stdout, stderr)
}

/// Runs `cmd`, which must fail without a panic: its stderr.
pub fn run_err(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run p2net");
    assert!(!out.status.success(), "{cmd:?} should have failed");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!stderr.contains("panicked"), "{cmd:?} panicked: {stderr}");
    stderr
}

/// A path as the `&str` an argument takes.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A noisy single-frame segmenter: every point independently (so the
/// errors differ from frame to frame) gets a wrong top class with
/// probability 0.4; the true class keeps a weaker, noisy share.
pub fn write_noisy_scores(dataset: &Path, scores: &Path, seqs: &[&str], seed: u64) {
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
