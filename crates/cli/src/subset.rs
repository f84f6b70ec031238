//! `p2net subset`: part of a dataset's frames as a dataset of its own
//! (links, not copies), for CPU budgets on the real SemanticKITTI.

use std::path::PathBuf;

use anyhow::Result;
use p2net_kitti::{Dataset, FrameSelection, parse_sequence_list, write_frame_subset};
use serde::Serialize;

use crate::args;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in SemanticKITTI layout
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Sequences to take, e.g. 00-03,08
    #[arg(long, value_name = "LIST")]
    pub sequences: String,
    /// The new dataset root (scans and labels are symbolic links into --dataset)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Keep every S-th scan (the previous frame of the subset is then S scans back)
    #[arg(long, value_name = "S", default_value_t = 1, value_parser = args::count)]
    pub frame_stride: usize,
    /// Keep at most N scans per sequence [default: all]
    #[arg(long, value_name = "N", value_parser = args::count)]
    pub max_frames: Option<usize>,
    /// Print JSON instead of text
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct SequenceSubset {
    id: String,
    /// Source scan numbers, in the subset's order (subset frame i is
    /// `source_frames[i]`).
    source_frames: Vec<u32>,
}

pub fn run(args: Args) -> Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    let out = Dataset::new(&args.out);
    let selection = FrameSelection {
        stride: args.frame_stride,
        max_frames: args.max_frames,
    };
    let mut done = Vec::new();
    for id in parse_sequence_list(&args.sequences)? {
        let seq = ds.sequence(&id)?;
        let frames = selection.pick(&seq.frames);
        write_frame_subset(&seq, &frames, &out.sequence_dir(&id))?;
        if !args.json {
            println!(
                "sequence {id}: {} of {} scans (stride {}, from scan {:06}) -> {}",
                frames.len(),
                seq.frames.len(),
                selection.stride,
                frames[0],
                out.sequence_dir(&id).display()
            );
        }
        done.push(SequenceSubset {
            id,
            source_frames: frames,
        });
    }
    if args.json {
        let v = serde_json::json!({
            "dataset": ds.root,
            "out": out.root,
            "frame_stride": selection.stride,
            "max_frames": selection.max_frames,
            "sequences": done,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    Ok(())
}
