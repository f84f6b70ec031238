use std::path::{Path, PathBuf};

/// Errors of the segmenters: a file that is wrong (named), a bad input or
/// setting, a device that cannot be used, or the data layer's errors.
#[derive(Debug, thiserror::Error)]
pub enum SegError {
    #[error(transparent)]
    Kitti(#[from] p2net_kitti::KittiError),
    #[error("{path}: {msg}")]
    File { path: PathBuf, msg: String },
    #[error("{path}: {what} differs: expected {expected}, found {found}")]
    Mismatch {
        path: PathBuf,
        what: String,
        expected: String,
        found: String,
    },
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    Device(String),
}

impl SegError {
    pub fn file(path: &Path, msg: impl Into<String>) -> SegError {
        SegError::File {
            path: path.to_path_buf(),
            msg: msg.into(),
        }
    }

    pub fn io(path: &Path, e: std::io::Error) -> SegError {
        SegError::file(path, e.to_string())
    }
}

pub type Result<T, E = SegError> = std::result::Result<T, E>;
