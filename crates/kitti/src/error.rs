use std::path::PathBuf;

pub type Result<T, E = KittiError> = std::result::Result<T, E>;

/// Everything that can be wrong with a dataset file. Each variant names the
/// file so that the message alone tells the user what to fix.
#[derive(Debug, thiserror::Error)]
pub enum KittiError {
    // The OS error is part of the message and deliberately not a
    // `#[source]`: error chains would otherwise print it twice.
    #[error("{path}: {err}")]
    Io { path: PathBuf, err: std::io::Error },
    #[error("{path}: size {len} bytes is not a multiple of 16 (4 float32 per point)")]
    ScanSize { path: PathBuf, len: u64 },
    #[error("{path}: size {len} bytes is not a multiple of 4 (one uint32 per point)")]
    LabelSize { path: PathBuf, len: u64 },
    #[error("{path}: point {index} has a non-finite value ({what})")]
    NonFinite {
        path: PathBuf,
        index: usize,
        what: String,
    },
    #[error("{path}: {found} labels, but the scan has {expected} points")]
    LabelCount {
        path: PathBuf,
        found: usize,
        expected: usize,
    },
    #[error("{path}, line {line}: {msg}")]
    Line {
        path: PathBuf,
        line: usize,
        msg: String,
    },
    #[error(
        "sequence {id}: no poses: {} does not exist; a dataset without poses works with `--poses odometry` (estimated from the scans) or `--poses FILE|DIR`",
        path.display()
    )]
    MissingPoses { id: String, path: PathBuf },
    #[error("{path}: {poses} poses for {scans} scans")]
    PoseCount {
        path: PathBuf,
        poses: usize,
        scans: usize,
    },
    #[error("{path}: {msg}")]
    Calib { path: PathBuf, msg: String },
    #[error("{path}: {msg}")]
    Scores { path: PathBuf, msg: String },
    #[error("label config {path}: {msg}")]
    Config { path: PathBuf, msg: String },
    /// A dataset directory, sequence or file that is not there.
    #[error("{path}: {reason}")]
    NotFound { path: PathBuf, reason: String },
    /// A file whose contents are not what its kind must hold.
    #[error("{path}: {reason}")]
    BadFormat { path: PathBuf, reason: String },
    /// A path or selection the operation refuses (no frames, an output
    /// that would replace its source).
    #[error("{path}: {reason}")]
    BadArgument { path: PathBuf, reason: String },
    #[error("{path}: {len} bytes is more than the {max} bytes a file may have")]
    TooLarge { path: PathBuf, len: u64, max: u64 },
    #[error("{path}: not a safetensors file: {msg}")]
    Safetensors { path: PathBuf, msg: String },
    #[error("sequence list {spec:?}: {msg}")]
    SequenceList { spec: String, msg: String },
    #[error(
        "{path}: point {index} has raw label id {id}, beyond the label config's lookup table ({table} ids; the official evaluator refuses it too)"
    )]
    RawIdOutOfRange {
        path: PathBuf,
        index: usize,
        id: u32,
        table: usize,
    },
}

impl KittiError {
    /// Whether the error is about a file that could not be read or written,
    /// or is not there (the Python package raises `OSError` for these,
    /// `ValueError` for a file that is there but wrong).
    pub fn is_io(&self) -> bool {
        matches!(
            self,
            KittiError::Io { .. } | KittiError::NotFound { .. } | KittiError::MissingPoses { .. }
        )
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        KittiError::Io {
            path: path.into(),
            err: source,
        }
    }
}
