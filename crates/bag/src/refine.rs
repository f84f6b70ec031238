//! `p2net bag refine` and `p2net bag import`: a copy of the bag, every
//! input record unchanged, plus a topic of labelled clouds, written to a
//! temporary file and renamed.

use std::borrow::Cow;
use std::cell::RefCell;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;
use mcap::{Attachment, WriteOptions};
use p2net_kitti::{Dataset, Scores, atomic_write_seekable, read_labels, read_scores};
use p2net_refiner::{InputFrame, Refiner};

use crate::cloud::{CloudPoints, ScoreFields, cloud_scores, encode_refined};
use crate::frames::{Item, cloud_error, decode, stream};
use crate::info::{BagInfo, info};
use crate::msg::{POINTCLOUD2, POINTCLOUD2_DEFINITION, PointCloud2};
use crate::poses::{PoseSource, Poses};
use crate::read::BagRecord;
use crate::{BagError, Progress, Result};

/// Where `bag refine` takes the segmenter's scores from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ScoreSource {
    /// Fields of the cloud itself (`--score-fields`, `prob_*` by default).
    Fields(ScoreFields),
    /// A SemanticKITTI score directory (`--scores DIR`):
    /// `DIR/sequences/SEQUENCE/scores/NNNNNN.npy` for cloud message NNNNNN,
    /// with a row per finite point (or per point: the NaN points' rows are
    /// dropped).
    Dir { root: PathBuf, sequence: String },
}

impl Default for ScoreSource {
    fn default() -> ScoreSource {
        ScoreSource::Fields(ScoreFields::default())
    }
}

#[derive(Clone, Debug, Default)]
pub struct RefineOptions {
    pub topic: String,
    /// The new topic; `TOPIC/refined` when `None`.
    pub out_topic: Option<String>,
    pub scores: ScoreSource,
    pub poses: PoseSource,
}

#[derive(Clone, Debug)]
pub struct ImportOptions {
    pub topic: String,
    /// The new topic; `TOPIC/refined` when `None`.
    pub out_topic: Option<String>,
    /// Labels: `PREDICTIONS/sequences/SEQUENCE/predictions/NNNNNN.label`
    /// for cloud message NNNNNN, one per finite point.
    pub predictions: PathBuf,
    pub sequence: String,
}

#[derive(Clone, Debug)]
pub struct RewriteSummary {
    pub out_topic: String,
    pub frames: usize,
    pub points: usize,
    /// Points without x, y, z (label 0, confidence 0 in the output).
    pub nan_points: usize,
    /// Messages copied unchanged.
    pub copied: u64,
    /// The input ends in the middle of a record: everything before the cut
    /// was written.
    pub truncated: bool,
}

/// The labels (raw ids) and confidences of a cloud's finite points.
type Labelled = (Vec<u32>, Vec<f32>);

fn out_topic(topic: &str, out: &Option<String>) -> String {
    out.clone().unwrap_or_else(|| format!("{topic}/refined"))
}

/// Copies `bag` to `out` with the new topic, `label_cloud` labelling each
/// cloud of `topic`.
fn rewrite(
    bag: &Path,
    survey: &BagInfo,
    topic: &str,
    new_topic: &str,
    out: &Path,
    progress: &mut dyn Progress,
    mut label_cloud: impl FnMut(u64, &PointCloud2, &CloudPoints) -> Result<Labelled>,
) -> Result<RewriteSummary> {
    let source = survey.cloud_topic(topic)?;
    if survey.topic(new_topic).is_some() {
        return Err(BagError::OutputTopicExists {
            path: bag.to_path_buf(),
            topic: new_topic.into(),
        });
    }
    progress.set_total(source.messages);
    let mut summary = RewriteSummary {
        out_topic: new_topic.into(),
        frames: 0,
        points: 0,
        nan_points: 0,
        copied: 0,
        truncated: false,
    };
    // The error that stopped the writer, kept whole: the atomic write
    // only carries io errors.
    let failure: RefCell<Option<BagError>> = RefCell::new(None);
    let written = atomic_write_seekable(out, |file| {
        let fail = |e: BagError| {
            let msg = e.to_string();
            *failure.borrow_mut() = Some(e);
            std::io::Error::other(msg)
        };
        let mcap_fail = |err: mcap::McapError| {
            fail(BagError::Mcap {
                path: out.to_path_buf(),
                err,
            })
        };
        let mut writer = WriteOptions::new()
            .profile("ros2")
            .library(concat!("p2net-bag/", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .create(&mut *file)
            .map_err(mcap_fail)?;
        // Ids above every input one: the input's records keep theirs.
        let schema_id = survey.max_schema_id.saturating_add(1);
        let channel_id = survey.max_channel_id.saturating_add(1);
        writer
            .add_schema_with_id(
                schema_id,
                POINTCLOUD2,
                "ros2msg",
                POINTCLOUD2_DEFINITION.as_bytes(),
            )
            .map_err(mcap_fail)?;
        let mut new_channel = None;
        let result = stream(bag, topic, |item| {
            let m = |err| BagError::Mcap {
                path: out.to_path_buf(),
                err,
            };
            match item {
                Item::Other(BagRecord::Schema(s)) => {
                    writer
                        .add_schema_with_id(s.id, &s.name, &s.encoding, &s.data)
                        .map_err(m)?;
                }
                Item::Other(BagRecord::Channel(c)) => {
                    writer
                        .add_channel_with_id(
                            c.id,
                            c.schema_id,
                            &c.topic,
                            &c.message_encoding,
                            &c.metadata,
                        )
                        .map_err(m)?;
                    // The new topic gets the QoS metadata of its source.
                    if c.topic == topic && new_channel.is_none() {
                        writer
                            .add_channel_with_id(
                                channel_id,
                                schema_id,
                                new_topic,
                                "cdr",
                                &c.metadata,
                            )
                            .map_err(m)?;
                        new_channel = Some(channel_id);
                    }
                }
                Item::Other(BagRecord::Message(msg)) => {
                    write_message(&mut writer, &msg).map_err(m)?;
                    summary.copied += 1;
                }
                Item::Other(BagRecord::Metadata(meta)) => {
                    writer.write_metadata(&meta).map_err(m)?;
                }
                Item::Other(BagRecord::Attachment(a)) => writer
                    .attach(&Attachment {
                        log_time: a.log_time,
                        create_time: a.create_time,
                        name: a.name,
                        media_type: a.media_type,
                        data: Cow::Owned(a.data),
                    })
                    .map_err(m)?,
                Item::Cloud { index, message } => {
                    write_message(&mut writer, &message).map_err(m)?;
                    summary.copied += 1;
                    let (cloud, points) = decode(bag, topic, index, &message.data)?;
                    let (labels, confidence) = label_cloud(index, &cloud, &points)?;
                    let data =
                        encode_refined(&points, cloud.height, cloud.width, &labels, &confidence);
                    let header = MessageHeader {
                        channel_id: new_channel.unwrap_or(channel_id),
                        sequence: index as u32,
                        log_time: message.log_time,
                        publish_time: message.publish_time,
                    };
                    writer.write_to_known_channel(&header, &data).map_err(m)?;
                    summary.frames += 1;
                    summary.points += points.kept.len();
                    summary.nan_points += points.len() - points.kept.len();
                    progress.inc(1);
                }
            }
            Ok(())
        });
        summary.truncated = result.map_err(fail)?;
        writer.finish().map_err(mcap_fail)?;
        Ok(())
    });
    if let Some(e) = failure.into_inner() {
        return Err(e);
    }
    written?;
    progress.finish();
    Ok(summary)
}

fn write_message<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
    msg: &crate::read::MessageRecord,
) -> mcap::McapResult<()> {
    let header = MessageHeader {
        channel_id: msg.channel_id,
        sequence: msg.sequence,
        log_time: msg.log_time,
        publish_time: msg.publish_time,
    };
    writer.write_to_known_channel(&header, &msg.data)
}

/// The scores of a cloud's finite points from a score file.
fn file_scores(
    root: &Path,
    sequence: &str,
    topic: &str,
    bag: &Path,
    index: u64,
    points: &CloudPoints,
    q: usize,
) -> Result<Scores> {
    let path = Dataset::new(root).frame_path(sequence, "scores", index as u32, "npy");
    if !path.is_file() {
        return Err(BagError::NoScoreFile {
            path: bag.to_path_buf(),
            topic: topic.into(),
            index,
            dir: Dataset::new(root).sequence_dir(sequence).join("scores"),
        });
    }
    let scores = read_scores(&path, None, Some(q))?;
    if scores.n == points.kept.len() {
        return Ok(scores);
    }
    if scores.n == points.len() {
        let mut data = Vec::with_capacity(points.kept.len() * q);
        for &i in &points.kept {
            data.extend_from_slice(scores.row(i as usize));
        }
        return Ok(Scores::new(points.kept.len(), q, data));
    }
    Err(BagError::ScorePoints {
        scores: path,
        topic: topic.into(),
        index,
        found: scores.n,
        expected: points.kept.len(),
    })
}

/// Refines every cloud of `options.topic` with `refiner` (reset first) and
/// writes the bag to `out` with the refined clouds as a new topic: x, y, z,
/// intensity, `label` (raw SemanticKITTI id), `confidence` (the refined
/// probability of that label), the input's header.
pub fn refine(
    bag: &Path,
    out: &Path,
    refiner: &mut Refiner,
    options: &RefineOptions,
    progress: &mut dyn Progress,
) -> Result<RewriteSummary> {
    let survey = info(bag)?;
    survey.cloud_topic(&options.topic)?;
    let mut poses = Poses::open(&options.poses, &survey, &options.topic)?;
    let q = refiner.num_classes();
    let topic = options.topic.as_str();
    refiner.reset();
    rewrite(
        bag,
        &survey,
        topic,
        &out_topic(topic, &options.out_topic),
        out,
        progress,
        |index, cloud, points| {
            let scores = match &options.scores {
                ScoreSource::Fields(fields) => cloud_scores(cloud, &points.kept, fields, q)
                    .map_err(|p| cloud_error(bag, topic, index, cloud, p, q))?,
                ScoreSource::Dir { root, sequence } => {
                    file_scores(root, sequence, topic, bag, index, points, q)?
                }
            };
            let scan = points.scan();
            let world_from_velo = poses.world_from_velo(index, &points.header, &scan)?;
            let frame = InputFrame::new(scan, scores, world_from_velo)
                .with_label(format!("{topic} message {index}"));
            let refined = refiner.push(frame)?;
            let confidence = refined
                .train_ids
                .iter()
                .enumerate()
                .map(|(i, &c)| refined.probs.row(i)[c as usize])
                .collect();
            Ok((refined.labels, confidence))
        },
    )
}

/// Writes a predictions folder into the bag as a new topic, as [`refine`]
/// does (confidence 1: label files carry none).
pub fn import(
    bag: &Path,
    out: &Path,
    options: &ImportOptions,
    progress: &mut dyn Progress,
) -> Result<RewriteSummary> {
    let survey = info(bag)?;
    let source = survey.cloud_topic(&options.topic)?;
    let dataset = Dataset::new(&options.predictions);
    let dir = dataset.sequence_dir(&options.sequence).join("predictions");
    let found = p2net_kitti::list_frames(&dir, "label")?.len();
    if found as u64 != source.messages {
        return Err(BagError::PredictionCount {
            dir,
            topic: options.topic.clone(),
            found,
            expected: source.messages as usize,
        });
    }
    let topic = options.topic.as_str();
    rewrite(
        bag,
        &survey,
        topic,
        &out_topic(topic, &options.out_topic),
        out,
        progress,
        |index, _, points| {
            let path = dataset.frame_path(&options.sequence, "predictions", index as u32, "label");
            let labels = read_labels(&path, Some(points.kept.len()))?;
            let confidence = vec![1.0; labels.len()];
            Ok((labels, confidence))
        },
    )
}
