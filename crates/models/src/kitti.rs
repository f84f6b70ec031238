//! P²Net training on a SemanticKITTI-layout dataset and a segmenter's
//! scores (`p2net train`): the training frames ([`KittiFrames`], a
//! [`TrainSource`]) and the official validation mIoU of a network on
//! labelled sequences ([`KittiValidation`]).

use p2net_kitti::{Dataset, LabelConfig, RawToTrain, Sequence, SequencePoses};
use p2net_metrics::ConfusionMatrix;
use p2net_refiner::{
    Refiner, RefinerError, RefinerOptions, ground_truth, preflight, refine_sequence,
};
use p2net_temporal::{FeatureLayout, features_for_frame};

use crate::engine::{PointSampler, SourceError, TrainSource};
use crate::{FoldedNet, SoftTargets, TrainFrame};

/// The sequences `ids` of `ds`, each checked before any work (scans,
/// labels, poses, a first score file of the label config's q).
fn open_sequences(
    ds: &Dataset,
    scores: &Dataset,
    ids: &[String],
    q: usize,
) -> Result<Vec<(Sequence, SequencePoses)>, RefinerError> {
    ids.iter()
        .map(|id| preflight(ds, scores, id, q, true))
        .collect()
}

/// Every frame of the training sequences, as P²Net's features (of
/// `layout`) and the ground-truth train ids.
pub struct KittiFrames {
    seqs: Vec<(Sequence, SequencePoses)>,
    items: Vec<(usize, u32)>,
    scores: Dataset,
    layout: FeatureLayout,
    q: usize,
    map: RawToTrain,
    /// `p2net distill`: the teacher's probabilities (a scores root) and
    /// their share of the loss.
    teacher: Option<(Dataset, f32)>,
}

impl KittiFrames {
    pub fn open(
        ds: &Dataset,
        scores: &Dataset,
        ids: &[String],
        layout: FeatureLayout,
        config: &LabelConfig,
    ) -> Result<KittiFrames, RefinerError> {
        let q = config.num_classes();
        let seqs = open_sequences(ds, scores, ids, q)?;
        let items = seqs
            .iter()
            .enumerate()
            .flat_map(|(s, (seq, _))| seq.frames.iter().map(move |&f| (s, f)))
            .collect();
        Ok(KittiFrames {
            seqs,
            items,
            scores: scores.clone(),
            layout,
            q,
            map: config.raw_to_train(),
            teacher: None,
        })
    }

    /// The frames with a teacher's probabilities as soft targets beside
    /// the labels (`weight`: the teacher's share of the loss, in [0, 1]),
    /// read from the scores root `teacher` ([`write_teacher_scores`]);
    /// every training frame's file is checked first.
    pub fn with_teacher(
        mut self,
        teacher: Dataset,
        weight: f32,
    ) -> Result<KittiFrames, RefinerError> {
        if !(0.0..=1.0).contains(&weight) {
            return Err(RefinerError::Option {
                what: "the teacher's weight".into(),
                msg: format!("{weight} is not in [0, 1]"),
            });
        }
        for (seq, _) in &self.seqs {
            for &f in &seq.frames {
                let path = teacher.frame_path(&seq.id, "scores", f, "npy");
                if !path.is_file() {
                    return Err(RefinerError::Sequence {
                        id: seq.id.clone(),
                        msg: format!("no teacher probabilities {}", path.display()),
                    });
                }
            }
        }
        self.teacher = Some((teacher, weight));
        Ok(self)
    }

    /// Points of every train id in the labels of the training frames (for
    /// class weights).
    pub fn train_id_counts(&self) -> Result<Vec<u64>, RefinerError> {
        let mut counts = vec![0u64; self.q];
        for (seq, _) in &self.seqs {
            for &frame in &seq.frames {
                let path = seq.label_path(frame);
                let labels = p2net_kitti::read_labels(&path, None)?;
                self.map.count_train_ids(&labels, &path, &mut counts)?;
            }
        }
        Ok(counts)
    }
}

impl TrainSource<TrainFrame> for KittiFrames {
    fn num_frames(&self) -> usize {
        self.items.len()
    }

    fn load(&self, index: usize, sampler: &PointSampler) -> Result<TrainFrame, SourceError> {
        let (s, frame) = self.items[index];
        let (seq, poses) = &self.seqs[s];
        let f = features_for_frame(seq, poses, Some(&self.scores), frame, &self.layout, self.q)?;
        let labels = ground_truth(seq, frame, f.n, &self.map)?;
        let soft = match &self.teacher {
            None => None,
            Some((teacher, weight)) => {
                let path = teacher.frame_path(&seq.id, "scores", frame, "npy");
                let probs = p2net_kitti::read_scores(&path, Some(f.n), Some(self.q))
                    .map_err(RefinerError::from)?;
                Some(SoftTargets {
                    probs: probs.data,
                    q: self.q,
                    weight: *weight,
                })
            }
        };
        Ok(sampler.apply(TrainFrame {
            n: f.n,
            cols: f.cols,
            features: f.data,
            labels,
            class_weights: None,
            head: Default::default(),
            soft,
        }))
    }
}

/// The official mIoU of refining labelled sequences with a network: every
/// `stride`-th frame scored, every frame through the history.
pub struct KittiValidation {
    seqs: Vec<(Sequence, SequencePoses)>,
    scores: Dataset,
    layout: FeatureLayout,
    config: LabelConfig,
    stride: usize,
}

impl KittiValidation {
    pub fn open(
        ds: &Dataset,
        scores: &Dataset,
        ids: &[String],
        layout: FeatureLayout,
        config: &LabelConfig,
        stride: usize,
    ) -> Result<KittiValidation, RefinerError> {
        Ok(KittiValidation {
            seqs: open_sequences(ds, scores, ids, config.num_classes())?,
            scores: scores.clone(),
            layout,
            config: config.clone(),
            stride,
        })
    }

    /// The validation mIoU (0..1) of `net`; NaN without sequences.
    pub fn miou(&self, net: &FoldedNet) -> Result<f64, RefinerError> {
        if self.seqs.is_empty() {
            return Ok(f64::NAN);
        }
        let q = self.config.num_classes();
        let map = self.config.raw_to_train();
        let mut conf = ConfusionMatrix::new(q);
        let options = RefinerOptions {
            config: self.config.clone(),
            ..RefinerOptions::default()
        };
        let mut refiner = Refiner::with_network(net.clone(), self.layout, options)?;
        for (seq, poses) in &self.seqs {
            refine_sequence(
                &mut refiner,
                seq,
                poses,
                &self.scores,
                self.stride,
                |sf| -> Result<(), RefinerError> {
                    let Some(refined) = sf.refined else {
                        return Ok(());
                    };
                    let gt = ground_truth(seq, sf.frame, refined.probs.n, &map)?;
                    conf.add_all(&refined.train_ids, &gt);
                    Ok(())
                },
            )?;
        }
        let ignore: Vec<bool> = (0..q).map(|c| self.config.is_ignored(c)).collect();
        Ok(conf.report(&ignore).miou)
    }
}

/// Refines every frame of the sequences `ids` with the teacher `refiner`
/// (float32) and writes its probabilities as a scores root at `out`
/// (`out/sequences/XX/scores/NNNNNN.npy`, float32, each file written
/// atomically): the soft targets of `p2net distill`. A sequence whose
/// files are all there already (an interrupted distill run) is kept as it
/// is. `progress(done, total)` after each frame. Returns the root.
pub fn write_teacher_scores(
    refiner: &mut Refiner,
    ds: &Dataset,
    scores: &Dataset,
    ids: &[String],
    out: &std::path::Path,
    mut progress: impl FnMut(usize, usize),
) -> Result<Dataset, RefinerError> {
    let q = refiner.num_classes();
    let seqs = open_sequences(ds, scores, ids, q)?;
    let root = Dataset::new(out);
    let total: usize = seqs.iter().map(|(s, _)| s.frames.len()).sum();
    let mut done = 0;
    for (seq, poses) in &seqs {
        let complete = seq
            .frames
            .iter()
            .all(|&f| root.frame_path(&seq.id, "scores", f, "npy").is_file());
        if complete {
            done += seq.frames.len();
            progress(done, total);
            continue;
        }
        refine_sequence(
            refiner,
            seq,
            poses,
            scores,
            1,
            |sf| -> Result<(), RefinerError> {
                if let Some(refined) = sf.refined {
                    p2net_kitti::write_scores(
                        &root.frame_path(&seq.id, "scores", sf.frame, "npy"),
                        &refined.probs,
                        p2net_kitti::ScoreDtype::F32,
                    )?;
                }
                done += 1;
                progress(done, total);
                Ok(())
            },
        )?;
    }
    Ok(root)
}
