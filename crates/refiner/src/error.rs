//! [`RefinerError`]: what can go wrong, each error naming the frame.

use p2net_infer::ModelError;
use p2net_temporal::TemporalError;

use crate::Method;

/// What can go wrong. Errors about a frame name it (its label).
#[derive(Debug, thiserror::Error)]
pub enum RefinerError {
    #[error("method {0} needs a model: the run directory of `p2net train`")]
    NeedsModel(Method),
    #[error("{what}: {msg}")]
    Option { what: String, msg: String },
    #[error("sequence {id}: {msg}")]
    Sequence { id: String, msg: String },
    #[error("{what}: the frame has no points; refining needs at least one")]
    EmptyFrame { what: String },
    #[error("{what}: {got} classes per point, but the label config has {expected} train ids")]
    WrongClasses {
        what: String,
        got: usize,
        expected: usize,
    },
    #[error("{what}: {msg}")]
    Shape { what: String, msg: String },
    #[error("{what}: {msg}")]
    NonFinite { what: String, msg: String },
    #[error("{what}: world_from_velo is not a rigid transform: {msg}")]
    NotRigid { what: String, msg: String },
    #[error(
        "{what}: {}; a sequence is pushed all with poses or all without (the refiner's odometry), until reset()",
        if *given { "a pose given after frames without one" } else { "no pose given after frames with one" }
    )]
    PoseMode { what: String, given: bool },
    #[error(transparent)]
    Odometry(#[from] p2net_odometry::OdometryError),
    #[error(transparent)]
    Temporal(#[from] TemporalError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Kitti(#[from] p2net_kitti::KittiError),
}

impl RefinerError {
    /// Whether the error is about reading or writing a file (the Python
    /// package raises `OSError` for these, `ValueError` for the rest).
    pub fn is_io(&self) -> bool {
        match self {
            RefinerError::Kitti(e) => e.is_io(),
            RefinerError::Temporal(e) => e.is_io(),
            RefinerError::Model(e) => e.is_io(),
            _ => false,
        }
    }
}

pub type Result<T, E = RefinerError> = std::result::Result<T, E>;
