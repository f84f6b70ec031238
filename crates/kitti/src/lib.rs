//! SemanticKITTI on disk: scans, labels, poses, calibration, times, score
//! files and the label configuration, read with checks that name the file
//! and the problem, and written atomically.
//!
//! Frames: "velo u" is the Velodyne frame of scan u, "cam u" the left
//! rectified camera (cam0) of scan u, and "world" the Velodyne frame of
//! scan 0 (as in SemanticKITTI's `generate_sequential.py`).

// unsafe: the vectorised exponential of the softmax (softmax.rs); every block has its SAFETY comment.
#![allow(unsafe_code)]

mod atomic;
mod config;
mod dataset;
mod error;
mod inspect;
mod labels;
mod poses;
mod read;
mod safetensors;
mod scan;
mod scores;
mod seqlist;
mod softmax;
mod stats;
mod subset;

pub use atomic::{atomic_write, atomic_write_bytes, atomic_write_seekable};
pub use config::{LabelConfig, MAX_RAW_ID, RawToTrain};
pub use dataset::{Dataset, PosesAt, Sequence, frame_file_name, list_frames};
pub use error::{KittiError, Result};
pub use inspect::{SequenceInfo, dataset_stats, inspect_sequence, label_totals};
pub use labels::{instance_id, read_labels, semantic_id, write_labels};
pub use poses::{
    Calib, SequencePoses, read_calib, read_poses, read_times, write_calib, write_poses, write_times,
};
pub use read::{MAX_FILE_BYTES, read_file, read_file_bounded, read_text_file};
pub use safetensors::{
    SafetensorsHeader, TensorInfo, canonical_safetensors, parse_safetensors_header,
};
pub use scan::{Scan, read_scan, write_scan};
pub use scores::{
    PROBABILITY_SUM_TOLERANCE, ScoreDtype, Scores, are_probabilities, argmax, read_matrix,
    read_scores, valid_argmax, write_scores,
};
pub use seqlist::{Shard, format_sequence_id, parse_sequence_list};
pub use softmax::{softmax_rows, softmax_rows_fast};
pub use stats::{
    DECILES, KITTI_110_CLASS_SHARES, REAL_KITTI, RealReference, ScanStats, StatsSummary,
};
pub use subset::{FrameSelection, write_frame_subset};
