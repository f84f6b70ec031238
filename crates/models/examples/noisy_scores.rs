//! Writes the scores of a deliberately inconsistent single-frame segmenter
//! for the labelled sequences of a dataset (for trying `p2net train` /
//! `p2net refine` on simulated data): every point independently gets a
//! wrong top class with probability 0.4, the true class a weaker noisy share.
//! `cargo run --release -p p2net-models --example noisy_scores -- DATASET SCORES 00,01 [SEED]`

use std::path::PathBuf;

use p2net_kitti::{Dataset, LabelConfig, ScoreDtype, Scores, semantic_id, write_scores};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        return Err("usage: noisy_scores DATASET SCORES SEQUENCES [SEED]".into());
    }
    let ds = Dataset::open(PathBuf::from(&args[1]))?;
    let out = PathBuf::from(&args[2]);
    let seed = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let config = LabelConfig::semantic_kitti();
    let q = config.num_classes();
    let map = config.raw_to_train();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for id in p2net_kitti::parse_sequence_list(&args[3])? {
        let seq = ds.sequence(&id)?;
        for &f in &seq.frames {
            let n = seq.read_scan(f)?.len();
            let labels = seq.read_labels(f, n)?;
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
            let path = out
                .join("sequences")
                .join(&id)
                .join("scores")
                .join(format!("{f:06}.npy"));
            write_scores(&path, &Scores::new(n, q, data), ScoreDtype::F16)?;
        }
        println!("sequence {id}: {} frames", seq.frames.len());
    }
    Ok(())
}
