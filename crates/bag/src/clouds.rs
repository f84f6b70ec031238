//! The clouds of one topic as an iterator, in one streamed pass (no
//! survey first): what `p2net.read_bag` in Python iterates.

use std::path::Path;

use crate::cloud::CloudPoints;
use crate::frames::decode;
use crate::msg::POINTCLOUD2;
use crate::read::{BagReader, BagRecord};
use crate::{BagError, Result};

/// The clouds of `topic` in file order, each decoded ([`CloudPoints`]:
/// its header, every point, which are finite). A topic that is not in
/// the bag is an error at the end of the file (listing its PointCloud2
/// topics); one of another type or encoding at its channel record. A
/// truncated file ends the iteration after the last complete cloud with
/// [`BagError::Truncated`].
pub struct Clouds {
    reader: BagReader,
    topic: String,
    channel: Option<u16>,
    index: u64,
    done: bool,
}

impl Clouds {
    pub fn open(path: &Path, topic: &str) -> Result<Clouds> {
        Ok(Clouds {
            reader: BagReader::open(path)?,
            topic: topic.into(),
            channel: None,
            index: 0,
            done: false,
        })
    }

    fn next_cloud(&mut self) -> Option<Result<CloudPoints>> {
        let path = self.reader.path().to_path_buf();
        loop {
            let record = match self.reader.next() {
                Some(Ok(r)) => r,
                Some(Err(e)) => return Some(Err(e)),
                None if self.channel.is_none() => {
                    let mut pointcloud_topics: Vec<String> = self
                        .reader
                        .channels()
                        .keys()
                        .filter_map(|id| self.reader.channel(*id))
                        .filter(|(_, schema)| *schema == POINTCLOUD2)
                        .map(|(c, _)| c.topic.clone())
                        .collect();
                    pointcloud_topics.sort();
                    return Some(Err(BagError::MissingTopic {
                        path,
                        topic: self.topic.clone(),
                        pointcloud_topics,
                    }));
                }
                None => return None,
            };
            match record {
                BagRecord::Channel(c) if c.topic == self.topic && self.channel.is_none() => {
                    let schema = self.reader.channel(c.id).map_or("", |(_, s)| s);
                    if schema != POINTCLOUD2 {
                        return Some(Err(BagError::TopicType {
                            path,
                            topic: c.topic,
                            found: schema.into(),
                            expected: POINTCLOUD2.into(),
                        }));
                    }
                    if c.message_encoding != "cdr" {
                        return Some(Err(BagError::MessageEncoding {
                            path,
                            topic: c.topic,
                            found: c.message_encoding,
                        }));
                    }
                    self.channel = Some(c.id);
                }
                BagRecord::Message(m) if Some(m.channel_id) == self.channel => {
                    let index = self.index;
                    self.index += 1;
                    return Some(decode(&path, &self.topic, index, &m.data).map(|(_, p)| p));
                }
                _ => {}
            }
        }
    }
}

impl Iterator for Clouds {
    type Item = Result<CloudPoints>;

    fn next(&mut self) -> Option<Result<CloudPoints>> {
        if self.done {
            return None;
        }
        let item = self.next_cloud();
        if !matches!(item, Some(Ok(_))) {
            self.done = true;
        }
        item
    }
}
