use std::path::PathBuf;

/// Errors of this crate; every one that concerns a file names it.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that must be there and is not (weights, a run's config).
    #[error("{path}: {reason}")]
    NotFound { path: PathBuf, reason: String },
    /// A file whose contents are wrong for this use (bad JSON, a missing
    /// or misshapen tensor, a stale calibration, a bad row).
    #[error("{path}: {reason}")]
    BadFormat { path: PathBuf, reason: String },
    /// A path this command refuses (an existing run without `--resume`).
    #[error("{path}: {reason}")]
    BadArgument { path: PathBuf, reason: String },
    /// What could not be serialised for writing to the file.
    #[error("{path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("{path}: this run was made with {what} = {found}, but {expected} was asked for")]
    Mismatch {
        path: PathBuf,
        what: String,
        expected: String,
        found: String,
    },
    #[error("bad input: {0}")]
    Input(String),
    #[error("device: {0}")]
    Device(String),
    #[error("training frame {index}: {source}")]
    Source {
        index: usize,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("validation after epoch {epoch}: {source}")]
    Validation {
        epoch: usize,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error(transparent)]
    Kitti(#[from] p2net_kitti::KittiError),
}

impl ModelError {
    /// Whether the error is about a file that could not be read or written,
    /// or is not there ([`p2net_kitti::KittiError::is_io`]).
    pub fn is_io(&self) -> bool {
        match self {
            ModelError::Io { .. } | ModelError::NotFound { .. } => true,
            ModelError::Kitti(e) => e.is_io(),
            _ => false,
        }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> ModelError {
        ModelError::Io {
            path: path.into(),
            source,
        }
    }
    pub fn not_found(path: impl Into<PathBuf>, reason: impl std::fmt::Display) -> ModelError {
        ModelError::NotFound {
            path: path.into(),
            reason: reason.to_string(),
        }
    }
    pub fn bad_format(path: impl Into<PathBuf>, reason: impl std::fmt::Display) -> ModelError {
        ModelError::BadFormat {
            path: path.into(),
            reason: reason.to_string(),
        }
    }
    pub fn bad_argument(path: impl Into<PathBuf>, reason: impl std::fmt::Display) -> ModelError {
        ModelError::BadArgument {
            path: path.into(),
            reason: reason.to_string(),
        }
    }
    pub fn write(path: impl Into<PathBuf>, reason: impl std::fmt::Display) -> ModelError {
        ModelError::Write {
            path: path.into(),
            reason: reason.to_string(),
        }
    }
}

pub type Result<T, E = ModelError> = std::result::Result<T, E>;
