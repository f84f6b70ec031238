//! p2net-bag: ROS 2 bags (MCAP) in and out: PointCloud2 and tf read
//! streamed, a topic exported to the SemanticKITTI layout, refined with a
//! [`p2net_refiner::Refiner`], and the labels written back as a topic.
//!
//! Every function streams the bag (memory bounded by a chunk and a few
//! clouds, not the bag's size) and reads it twice at most: once for its
//! topics and tf ([`info`]), once for the clouds.

mod cdr;
mod cloud;
mod clouds;
mod error;
mod export;
mod frames;
mod info;
mod msg;
mod poses;
mod read;
mod refine;
mod tf;

pub use cdr::{CdrReader, CdrWriter};
pub use cloud::{
    CloudPoints, CloudProblem, ScoreFields, cloud_points, cloud_scores, encode_refined,
    refined_fields,
};
pub use clouds::Clouds;
pub use error::{BagError, Result, TransformMissing};
pub use export::{ExportOptions, ExportSummary, export};
pub use info::{BagInfo, CloudLayout, TopicInfo, info};
pub use msg::{
    Datatype, Header, POINTCLOUD2, POINTCLOUD2_DEFINITION, PointCloud2, PointField, TF_MESSAGE,
    Time, TransformStamped, decode_tf_message, encode_pointcloud2, encode_tf_message,
};
pub use poses::{PoseSource, Poses};
pub use read::{
    AttachmentRecord, BagReader, BagRecord, ChannelRecord, MessageRecord, SchemaRecord,
};
pub use refine::{ImportOptions, RefineOptions, RewriteSummary, ScoreSource, import, refine};
pub use tf::TfTree;

/// Progress of a long pass over a bag, drawn by the caller (the CLI's
/// bar); every method does nothing by default, and `()` is no progress.
pub trait Progress {
    /// The number of clouds to come.
    fn set_total(&mut self, _clouds: u64) {}
    /// `clouds` more are done.
    fn inc(&mut self, _clouds: u64) {}
    fn finish(&mut self) {}
}

impl Progress for () {}
