//! A SemanticKITTI sequence on disk streamed through a [`Refiner`].

use std::sync::mpsc;

use p2net_kitti::{Dataset, RawToTrain, Sequence, SequencePoses};
use p2net_temporal::load_frame;

use crate::{InputFrame, Prepared, Refined, Refiner, RefinerError, Result};

/// Ground-truth train ids of a frame's `n` points, by the official rule
/// ([`RawToTrain::train_ids`]: the same as `p2net eval`'s).
pub fn ground_truth(seq: &Sequence, frame: u32, n: usize, map: &RawToTrain) -> Result<Vec<u32>> {
    let raw = seq.read_labels(frame, n)?;
    Ok(map.train_ids(&raw, &seq.label_path(frame))?)
}

/// Checks that sequence `id` of `ds` can be worked on before any work
/// starts: scans, labels where `need_labels`, poses for every scan (where
/// the dataset reads them from: [`Dataset::poses_at`]), a first score file
/// under `scores` with `q` classes.
pub fn preflight(
    ds: &Dataset,
    scores: &Dataset,
    id: &str,
    q: usize,
    need_labels: bool,
) -> Result<(Sequence, SequencePoses)> {
    let bad = |msg: String| RefinerError::Sequence {
        id: id.to_string(),
        msg,
    };
    let seq = ds.sequence(id)?;
    if seq.frames.is_empty() {
        return Err(bad(format!("no scans in {}", seq.dir.display())));
    }
    if need_labels && !seq.has_labels() {
        return Err(bad(format!("no labels/ in {}", seq.dir.display())));
    }
    let poses = match seq.poses() {
        Ok(p) => p,
        // Says itself which sequence and what to do.
        Err(e @ p2net_kitti::KittiError::MissingPoses { .. }) => return Err(e.into()),
        Err(e) => return Err(bad(format!("poses and calibration: {e}"))),
    };
    let last = *seq.frames.last().expect("not empty") as usize;
    if poses.len() <= last {
        return Err(bad(format!(
            "{} poses in {}, but scans up to frame {last}",
            poses.len(),
            seq.poses_path().display()
        )));
    }
    load_frame(&seq, Some(scores), seq.frames[0], q).map_err(|e| bad(format!("scores: {e}")))?;
    Ok((seq, poses))
}

/// One frame of [`refine_sequence`].
#[derive(Debug)]
pub struct SequenceFrame {
    /// The frame number (`NNNNNN`).
    pub frame: u32,
    /// `None` for a frame only observed (not every `stride`-th).
    pub refined: Option<Refined>,
}

/// Refines every `stride`-th frame of `seq` (1: all) with the scores under
/// `scores` (`SCORES/sequences/XX/scores/NNNNNN.npy`) and hands each frame
/// to `consume`, in frame order. The refiner is reset first. A producer
/// thread reads the files and runs the history stage (nearest neighbours,
/// features) up to two frames ahead while this thread runs the network.
pub fn refine_sequence<E: From<crate::RefinerError>>(
    refiner: &mut Refiner,
    seq: &Sequence,
    poses: &SequencePoses,
    scores: &Dataset,
    stride: usize,
    mut consume: impl FnMut(SequenceFrame) -> Result<(), E>,
) -> Result<(), E> {
    let scorer = refiner.scorer();
    prepare_sequence(refiner, seq, poses, scores, stride, |frame, prepared| {
        let refined = prepared.map(|p| scorer.finish(p)).transpose()?;
        consume(SequenceFrame { frame, refined })
    })
}

/// The history stage of [`refine_sequence`] alone: `consume` gets each
/// frame's [`Prepared`] input of the network (`None` for a frame only
/// observed), e.g. to measure the network on it (`p2net calibrate`).
pub fn prepare_sequence<E: From<crate::RefinerError>>(
    refiner: &mut Refiner,
    seq: &Sequence,
    poses: &SequencePoses,
    scores: &Dataset,
    stride: usize,
    mut consume: impl FnMut(u32, Option<Prepared>) -> Result<(), E>,
) -> Result<(), E> {
    refiner.reset();
    let q = refiner.num_classes();
    let stride = stride.max(1);
    std::thread::scope(|scope| -> Result<(), E> {
        let (tx, rx) = mpsc::sync_channel::<Result<(u32, Option<Prepared>)>>(2);
        scope.spawn(move || {
            for (pos, &frame) in seq.frames.iter().enumerate() {
                let item = (|| -> Result<(u32, Option<Prepared>)> {
                    let (scan, sc) = load_frame(seq, Some(scores), frame, q)?;
                    let input = InputFrame {
                        scan,
                        scores: sc,
                        world_from_velo: Some(poses.world_from_velo(frame as usize)),
                        label: Some(format!("sequence {} frame {frame}", seq.id)),
                    };
                    if pos % stride == 0 {
                        Ok((frame, Some(refiner.prepare(input)?)))
                    } else {
                        refiner.observe(input)?;
                        Ok((frame, None))
                    }
                })();
                let failed = item.is_err();
                if tx.send(item).is_err() || failed {
                    return;
                }
            }
        });
        for item in rx {
            let (frame, prepared) = item?;
            consume(frame, prepared)?;
        }
        Ok(())
    })
}
