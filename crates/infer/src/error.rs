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
    #[error("{path}: {msg}")]
    File { path: PathBuf, msg: String },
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
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> ModelError {
        ModelError::Io {
            path: path.into(),
            source,
        }
    }
    pub fn file(path: impl Into<PathBuf>, msg: impl std::fmt::Display) -> ModelError {
        ModelError::File {
            path: path.into(),
            msg: msg.to_string(),
        }
    }
}

pub type Result<T, E = ModelError> = std::result::Result<T, E>;
