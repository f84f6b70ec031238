//! The clouds of one topic, streamed in message order, decoded and
//! checked; problems become [`BagError`]s naming file, topic and index.

use std::path::Path;

use crate::cloud::{CloudPoints, CloudProblem, cloud_points};
use crate::msg::PointCloud2;
use crate::read::{BagReader, BagRecord, MessageRecord};
use crate::{BagError, Result};

/// Turns a cloud's problem into the error naming where it is.
pub(crate) fn cloud_error(
    path: &Path,
    topic: &str,
    index: u64,
    cloud: &PointCloud2,
    problem: CloudProblem,
    q: usize,
) -> BagError {
    let (path, topic) = (path.to_path_buf(), topic.to_string());
    let fields = || cloud.fields.iter().map(|f| f.name.clone()).collect();
    match problem {
        CloudProblem::NoCoordinate { axis } => BagError::NoCoordinate {
            path,
            topic,
            index,
            axis: axis.into(),
            fields: fields(),
        },
        CloudProblem::Layout(msg) => BagError::CloudLayout {
            path,
            topic,
            index,
            msg,
        },
        CloudProblem::NoScores { what } => BagError::NoScores {
            path,
            topic,
            index,
            what,
            fields: fields(),
        },
        CloudProblem::ScoreCount { found } => BagError::ScoreCount {
            path,
            topic,
            index,
            found,
            expected: q,
        },
    }
}

pub(crate) fn decode<'a>(
    path: &Path,
    topic: &str,
    index: u64,
    data: &'a [u8],
) -> Result<(PointCloud2<'a>, CloudPoints)> {
    let cloud = PointCloud2::decode(data).map_err(|msg| BagError::Cdr {
        path: path.to_path_buf(),
        topic: topic.to_string(),
        index,
        msg,
    })?;
    let points = cloud_points(&cloud).map_err(|p| cloud_error(path, topic, index, &cloud, p, 0))?;
    Ok((cloud, points))
}

/// What the streaming loop hands on: every record (for a copy of the bag)
/// and, for the clouds of the topic, their index.
pub(crate) enum Item {
    Other(BagRecord),
    Cloud { index: u64, message: MessageRecord },
}

/// Streams `path`'s records; `on_item` sees each. Returns whether the file
/// was truncated (every record before the cut was handed on); a truncated
/// file without a single cloud of the topic is an error.
pub(crate) fn stream(
    path: &Path,
    topic: &str,
    mut on_item: impl FnMut(Item) -> Result<()>,
) -> Result<bool> {
    let mut reader = BagReader::open(path)?;
    let mut index = 0u64;
    while let Some(record) = reader.next() {
        let record = match record {
            Ok(r) => r,
            Err(e @ BagError::Truncated { .. }) => {
                if index == 0 {
                    return Err(e);
                }
                return Ok(true);
            }
            Err(e) => return Err(e),
        };
        let is_cloud = match &record {
            BagRecord::Message(m) => reader
                .channel(m.channel_id)
                .is_some_and(|(c, _)| c.topic == topic),
            _ => false,
        };
        match record {
            BagRecord::Message(message) if is_cloud => {
                on_item(Item::Cloud { index, message })?;
                index += 1;
            }
            other => on_item(Item::Other(other))?,
        }
    }
    Ok(false)
}
