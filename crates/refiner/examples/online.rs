//! Online use of the [`Refiner`]: feed a sequence frame by frame, as a
//! robot would (scan, the segmenter's probabilities, the pose), and check
//! that every label equals the file `p2net refine` wrote, bit for bit.
//!
//! ```sh
//! p2net refine --dataset sim --scores scores --sequences 04 --out refined --method p2net --model runs/p2net
//! cargo run --release -p p2net-refiner --example online -- sim scores refined 04 p2net runs/p2net
//! ```
//!
//! `crates/cli/tests/refiner_cli.rs` runs [`check_sequence`] against the
//! CLI for every method.

use std::path::Path;

use p2net_kitti::{Dataset, read_labels, read_scores};
use p2net_refiner::{InputFrame, Method, Refiner, RefinerOptions};

/// Pushes every frame of sequence `id` through `refiner` and compares the
/// labels with `refined/sequences/ID/predictions/NNNNNN.label`. Returns the
/// number of frames and points checked; the first difference is an error.
pub fn check_sequence(
    refiner: &mut Refiner,
    dataset: &Path,
    scores: &Path,
    refined: &Path,
    id: &str,
) -> Result<(usize, usize), Box<dyn std::error::Error>> {
    let ds = Dataset::open(dataset)?;
    let seq = ds.sequence(id)?;
    let poses = seq.poses()?;
    let scores = Dataset::open(scores)?;
    let out = Dataset::new(refined);
    refiner.reset();
    let mut points = 0;
    for &frame in &seq.frames {
        // What a robot has at time t: the scan, its segmenter's output, the pose.
        let scan = seq.read_scan(frame)?;
        let probs = read_scores(
            &scores.frame_path(id, "scores", frame, "npy"),
            Some(scan.len()),
            None,
        )?;
        let world_from_velo = poses.world_from_velo(frame as usize);
        let result = refiner.push(InputFrame::new(scan, probs, world_from_velo))?;

        let path = out.frame_path(id, "predictions", frame, "label");
        let cli = read_labels(&path, Some(result.labels.len()))?;
        if let Some(i) = (0..cli.len()).find(|&i| cli[i] != result.labels[i]) {
            return Err(format!(
                "{}: point {i} is {} in the file, {} online",
                path.display(),
                cli[i],
                result.labels[i]
            )
            .into());
        }
        points += cli.len();
    }
    Ok((seq.frames.len(), points))
}

#[allow(dead_code)]
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 5 {
        eprintln!("usage: online DATASET SCORES REFINED SEQUENCE METHOD [RUN]");
        std::process::exit(2);
    }
    let method: Method = args[4].parse()?;
    let options = RefinerOptions {
        method,
        ..RefinerOptions::default()
    };
    let mut refiner = Refiner::load(args.get(5).map(Path::new), options)?;
    let (frames, points) = check_sequence(
        &mut refiner,
        Path::new(&args[0]),
        Path::new(&args[1]),
        Path::new(&args[2]),
        &args[3],
    )?;
    println!(
        "{method}: {frames} frames, {points} points pushed one frame at a time; \
         every label equals `p2net refine`'s"
    );
    Ok(())
}
