use std::path::PathBuf;

pub type Result<T, E = BagError> = std::result::Result<T, E>;

/// Everything that can be wrong with a bag, its topics and messages. Each
/// variant names the file, and the topic and message index (0-based, in
/// the topic's file order) where one is concerned.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    // The OS error is part of the message and deliberately not a
    // `#[source]`: error chains would otherwise print it twice.
    #[error("{path}: {err}")]
    Io { path: PathBuf, err: std::io::Error },
    #[error("{path}: not a readable MCAP file: {err}")]
    Mcap { path: PathBuf, err: mcap::McapError },
    #[error(
        "{path}: the file ends in the middle of a record after {messages} complete messages (truncated)"
    )]
    Truncated { path: PathBuf, messages: u64 },
    #[error("{path}: no topic {topic:?}; its PointCloud2 topics: {}", list(.pointcloud_topics))]
    MissingTopic {
        path: PathBuf,
        topic: String,
        pointcloud_topics: Vec<String>,
    },
    #[error("{path}: topic {topic:?} has type {found:?}, expected {expected:?}")]
    TopicType {
        path: PathBuf,
        topic: String,
        found: String,
        expected: String,
    },
    #[error("{path}: topic {topic:?} has message encoding {found:?}, expected \"cdr\"")]
    MessageEncoding {
        path: PathBuf,
        topic: String,
        found: String,
    },
    #[error("{path}: topic {topic:?}, message {index}: CDR: {msg}")]
    Cdr {
        path: PathBuf,
        topic: String,
        index: u64,
        msg: String,
    },
    #[error("{path}: topic {topic:?}, message {index}: the cloud has no {axis:?} field (fields: {})", list(.fields))]
    NoCoordinate {
        path: PathBuf,
        topic: String,
        index: u64,
        axis: String,
        fields: Vec<String>,
    },
    #[error("{path}: topic {topic:?}, message {index}: {msg}")]
    CloudLayout {
        path: PathBuf,
        topic: String,
        index: u64,
        msg: String,
    },
    #[error(
        "{path}: topic {topic:?}, message {index}: {found} score values per point, but the label config has {expected} classes"
    )]
    ScoreCount {
        path: PathBuf,
        topic: String,
        index: u64,
        found: usize,
        expected: usize,
    },
    #[error("{path}: topic {topic:?}, message {index}: no score fields {what} (fields: {})", list(.fields))]
    NoScores {
        path: PathBuf,
        topic: String,
        index: u64,
        what: String,
        fields: Vec<String>,
    },
    #[error(
        "{scores}: {found} score rows, but message {index} of topic {topic:?} has {expected} points"
    )]
    ScorePoints {
        scores: PathBuf,
        topic: String,
        index: u64,
        found: usize,
        expected: usize,
    },
    #[error(
        "{path}: topic {topic:?}, message {index}: no score file (message {index} is frame {index} of {dir})"
    )]
    NoScoreFile {
        path: PathBuf,
        topic: String,
        index: u64,
        dir: PathBuf,
    },
    #[error("{0}")]
    NoTransform(Box<TransformMissing>),
    #[error("{path}: {msg}")]
    Tf { path: PathBuf, msg: String },
    #[error("{path}: {found} poses for {expected} messages of topic {topic:?}")]
    PoseCount {
        path: PathBuf,
        topic: String,
        found: usize,
        expected: usize,
    },
    #[error("{dir}: {found} prediction files, but topic {topic:?} has {expected} messages")]
    PredictionCount {
        dir: PathBuf,
        topic: String,
        found: usize,
        expected: usize,
    },
    #[error("{path}: topic {topic:?} already exists; name the output topic otherwise")]
    OutputTopicExists { path: PathBuf, topic: String },
    #[error("{path}: topic {topic:?}, message {index}: odometry: {err}")]
    Odometry {
        path: PathBuf,
        topic: String,
        index: u64,
        err: p2net_odometry::OdometryError,
    },
    #[error(transparent)]
    Kitti(#[from] p2net_kitti::KittiError),
    #[error(transparent)]
    Refiner(#[from] p2net_refiner::RefinerError),
}

fn list(items: &[String]) -> String {
    if items.is_empty() {
        "none".into()
    } else {
        items.join(", ")
    }
}

impl BagError {
    pub(crate) fn io(path: impl Into<PathBuf>, err: std::io::Error) -> BagError {
        BagError::Io {
            path: path.into(),
            err,
        }
    }
}

/// [`BagError::NoTransform`]: a cloud whose pose tf cannot give.
#[derive(Debug, thiserror::Error)]
#[error(
    "{path}: topic {topic:?}, message {index} (stamp {stamp:.9} s): no transform from {fixed_frame:?} to {frame:?}: {msg}"
)]
pub struct TransformMissing {
    pub path: PathBuf,
    pub topic: String,
    pub index: u64,
    pub stamp: f64,
    pub fixed_frame: String,
    pub frame: String,
    pub msg: String,
}
