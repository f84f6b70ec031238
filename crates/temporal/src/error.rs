use std::path::PathBuf;

/// What can go wrong in the temporal stage. Errors about a file name it.
#[derive(Debug, thiserror::Error)]
pub enum TemporalError {
    #[error(transparent)]
    Kitti(#[from] p2net_kitti::KittiError),
    #[error("{what}: the frame has no points; nearest neighbours need at least one")]
    EmptyFrame { what: String },
    #[error("{what}: {msg}")]
    Scores { what: String, msg: String },
    #[error("{what}: {msg}")]
    Scan { what: String, msg: String },
    #[error("K = {0} previous frames: need at least 1")]
    BadPrev(usize),
    #[error("rangenet-knn: {0}")]
    RangenetKnn(String),
    #[error("feature layout: {0}")]
    Layout(String),
    #[error("frame {frame} is not in sequence {sequence} (it has frames {first}..={last})")]
    NoSuchFrame {
        sequence: String,
        frame: u32,
        first: u32,
        last: u32,
    },
    #[error("kd-tree construction failed for {what}: {msg}")]
    Tree { what: String, msg: String },
    #[error("stage {stage} on {what}: {msg}")]
    Stage {
        stage: String,
        what: String,
        msg: String,
    },
    /// A file the stage needs that is not there.
    #[error("{path}: {reason}")]
    NotFound { path: PathBuf, reason: String },
}

impl TemporalError {
    /// Whether the error is about a file that could not be read or written,
    /// or is not there ([`p2net_kitti::KittiError::is_io`]).
    pub fn is_io(&self) -> bool {
        match self {
            TemporalError::NotFound { .. } => true,
            TemporalError::Kitti(e) => e.is_io(),
            _ => false,
        }
    }
}
