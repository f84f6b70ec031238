//! One streamed pass over a bag: its topics, message counts and time span,
//! each PointCloud2 topic's layout, and the tf tree (`p2net bag info`, and
//! the first pass of export, refine and import).

use std::fmt;
use std::path::{Path, PathBuf};

use crate::msg::{Datatype, POINTCLOUD2, PointCloud2, PointField, TF_MESSAGE, decode_tf_message};
use crate::read::{BagReader, BagRecord};
use crate::tf::TfTree;
use crate::{BagError, Result};

/// One topic (channel) of a bag.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicInfo {
    pub channel_id: u16,
    pub topic: String,
    /// The message type (the schema's name, e.g. `sensor_msgs/msg/PointCloud2`).
    pub message_type: String,
    pub message_encoding: String,
    pub messages: u64,
    /// Log times of the first and last message (ns).
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    /// The PointCloud2 layout, for PointCloud2 topics with a message.
    pub cloud: Option<CloudLayout>,
}

/// A PointCloud2 topic's layout: that of its first message; `dense` and
/// `organized` over all of them.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudLayout {
    pub fields: Vec<PointField>,
    pub point_step: u32,
    pub height: u32,
    pub width: u32,
    /// Some message has height > 1.
    pub organized: bool,
    /// Every message says is_dense.
    pub dense: bool,
    pub big_endian: bool,
    /// Fewest and most points of a message.
    pub min_points: usize,
    pub max_points: usize,
}

/// What `p2net bag info` prints.
#[derive(Clone, Debug)]
pub struct BagInfo {
    pub path: PathBuf,
    pub topics: Vec<TopicInfo>,
    pub messages: u64,
    /// Log times of the first and last message of the bag (ns).
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    /// The file ends before its data end record: every message before the
    /// cut was read.
    pub truncated: bool,
    /// Transforms on /tf and /tf_static, by frame (child <- parent).
    pub tf: TfTree,
    /// The first problem with /tf or /tf_static, raised when tf poses are
    /// asked for.
    pub tf_problem: Option<String>,
    pub max_schema_id: u16,
    pub max_channel_id: u16,
}

impl BagInfo {
    pub fn topic(&self, name: &str) -> Option<&TopicInfo> {
        self.topics.iter().find(|t| t.topic == name)
    }

    pub fn pointcloud_topics(&self) -> Vec<String> {
        self.topics
            .iter()
            .filter(|t| t.message_type == POINTCLOUD2)
            .map(|t| t.topic.clone())
            .collect()
    }

    /// The PointCloud2 topic `name`, or the error saying why not.
    pub fn cloud_topic(&self, name: &str) -> Result<&TopicInfo> {
        let t = self.topic(name).ok_or_else(|| BagError::MissingTopic {
            path: self.path.clone(),
            topic: name.into(),
            pointcloud_topics: self.pointcloud_topics(),
        })?;
        if t.message_type != POINTCLOUD2 {
            return Err(BagError::TopicType {
                path: self.path.clone(),
                topic: name.into(),
                found: t.message_type.clone(),
                expected: POINTCLOUD2.into(),
            });
        }
        if t.message_encoding != "cdr" {
            return Err(BagError::MessageEncoding {
                path: self.path.clone(),
                topic: name.into(),
                found: t.message_encoding.clone(),
            });
        }
        Ok(t)
    }
}

/// Reads the bag once, streamed (`p2net bag info`).
pub fn info(path: &Path) -> Result<BagInfo> {
    let mut reader = BagReader::open(path)?;
    let mut out = BagInfo {
        path: path.to_path_buf(),
        topics: Vec::new(),
        messages: 0,
        start_ns: None,
        end_ns: None,
        truncated: false,
        tf: TfTree::default(),
        tf_problem: None,
        max_schema_id: 0,
        max_channel_id: 0,
    };
    while let Some(record) = reader.next() {
        let record = match record {
            Ok(r) => r,
            // Nothing readable before the cut (not even a channel): the
            // error itself, not an empty bag.
            Err(e @ BagError::Truncated { .. }) if out.topics.is_empty() => return Err(e),
            Err(BagError::Truncated { .. }) => {
                out.truncated = true;
                break;
            }
            Err(e) => return Err(e),
        };
        let m = match record {
            BagRecord::Schema(s) => {
                out.max_schema_id = out.max_schema_id.max(s.id);
                continue;
            }
            BagRecord::Channel(c) => {
                out.max_channel_id = out.max_channel_id.max(c.id);
                if !out.topics.iter().any(|t| t.channel_id == c.id) {
                    let message_type = reader.channel(c.id).map_or("", |(_, s)| s).to_string();
                    out.topics.push(TopicInfo {
                        channel_id: c.id,
                        topic: c.topic,
                        message_type,
                        message_encoding: c.message_encoding,
                        messages: 0,
                        first_ns: None,
                        last_ns: None,
                        cloud: None,
                    });
                }
                continue;
            }
            BagRecord::Message(m) => m,
            _ => continue,
        };
        out.messages += 1;
        out.start_ns = Some(out.start_ns.map_or(m.log_time, |s| s.min(m.log_time)));
        out.end_ns = Some(out.end_ns.map_or(m.log_time, |s| s.max(m.log_time)));
        let Some(t) = out.topics.iter_mut().find(|t| t.channel_id == m.channel_id) else {
            continue; // the reader refuses unknown channels
        };
        let index = t.messages;
        t.messages += 1;
        t.first_ns = Some(t.first_ns.map_or(m.log_time, |s| s.min(m.log_time)));
        t.last_ns = Some(t.last_ns.map_or(m.log_time, |s| s.max(m.log_time)));
        if t.message_encoding != "cdr" {
            continue;
        }
        if t.message_type == POINTCLOUD2 {
            let cloud = PointCloud2::decode(&m.data).map_err(|msg| BagError::Cdr {
                path: path.to_path_buf(),
                topic: t.topic.clone(),
                index,
                msg,
            })?;
            let n = cloud.points();
            match &mut t.cloud {
                None => {
                    t.cloud = Some(CloudLayout {
                        fields: cloud.fields.clone(),
                        point_step: cloud.point_step,
                        height: cloud.height,
                        width: cloud.width,
                        organized: cloud.height > 1,
                        dense: cloud.is_dense,
                        big_endian: cloud.is_bigendian,
                        min_points: n,
                        max_points: n,
                    });
                }
                Some(l) => {
                    l.organized |= cloud.height > 1;
                    l.dense &= cloud.is_dense;
                    l.min_points = l.min_points.min(n);
                    l.max_points = l.max_points.max(n);
                }
            }
        } else if t.message_type == TF_MESSAGE
            && (t.topic == "/tf" || t.topic == "/tf_static")
            && out.tf_problem.is_none()
        {
            let is_static = t.topic == "/tf_static";
            let added = decode_tf_message(&m.data)
                .and_then(|ts| ts.iter().try_for_each(|tr| out.tf.add(tr, is_static)));
            if let Err(msg) = added {
                out.tf_problem = Some(format!("{}, message {index}: {msg}", t.topic));
            }
        }
    }
    Ok(out)
}

fn seconds(ns: Option<u64>) -> String {
    ns.map_or("-".into(), |ns| format!("{:.3}", ns as f64 * 1e-9))
}

impl fmt::Display for BagInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.path.display())?;
        let span = match (self.start_ns, self.end_ns) {
            (Some(a), Some(b)) => format!(", {:.3} s", (b - a) as f64 * 1e-9),
            _ => String::new(),
        };
        writeln!(
            f,
            "  {} messages, {} topics, log time {} .. {}{span}",
            self.messages,
            self.topics.len(),
            seconds(self.start_ns),
            seconds(self.end_ns)
        )?;
        if self.truncated {
            writeln!(
                f,
                "  TRUNCATED: the file ends in the middle of a record; the {} messages before the cut are listed",
                self.messages
            )?;
        }
        for t in &self.topics {
            writeln!(
                f,
                "  {}  {}  {} messages  {} .. {}",
                t.topic,
                t.message_type,
                t.messages,
                seconds(t.first_ns),
                seconds(t.last_ns)
            )?;
            if let Some(c) = &t.cloud {
                let points = if c.min_points == c.max_points {
                    format!("{} points", c.min_points)
                } else {
                    format!("{} .. {} points", c.min_points, c.max_points)
                };
                writeln!(
                    f,
                    "    {points}, height {} width {}, point_step {}, organized {}, dense {}, big-endian {}",
                    c.height, c.width, c.point_step, c.organized, c.dense, c.big_endian
                )?;
                for field in &c.fields {
                    let dt = Datatype::from_code(field.datatype)
                        .map_or(format!("datatype {}", field.datatype), |d| d.name().into());
                    writeln!(
                        f,
                        "    field {:<12} {:<8} offset {:>3} count {}",
                        field.name, dt, field.offset, field.count
                    )?;
                }
            }
        }
        if let Some(p) = &self.tf_problem {
            writeln!(f, "  tf: {p}")?;
        }
        Ok(())
    }
}
