use std::path::{Path, PathBuf};

use glam::DMat4;

use crate::{
    KittiError, Result, Scan, SequencePoses, read_calib, read_labels, read_poses, read_scan,
};

/// A dataset root in SemanticKITTI layout: `ROOT/sequences/XX/...`. The same
/// type serves prediction and score roots, which share the layout.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    /// Where the sequences' poses are read from, when not from their own
    /// `poses.txt` (`--poses FILE|DIR`, or the odometry's cache).
    pub poses_at: Option<PosesAt>,
}

/// Poses kept outside a dataset (`--poses`), in the SemanticKITTI
/// convention (camera frame). Their calibration: `calib.txt` beside them
/// (`Dir` only), else the sequence's own, else an identity `Tr`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PosesAt {
    /// One `poses.txt`, for the one sequence worked on.
    File(PathBuf),
    /// A SemanticKITTI-layout root: `DIR/sequences/SS/poses.txt`.
    Dir(PathBuf),
}

/// The path of a frame's file: `NNNNNN.ext`.
pub fn frame_file_name(frame: u32, ext: &str) -> String {
    format!("{frame:06}.{ext}")
}

/// Frame numbers of the files `NNNNNN.ext` in `dir`, sorted. Other files are
/// ignored; a missing directory is an empty list.
pub fn list_frames(dir: &Path, ext: &str) -> Result<Vec<u32>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(KittiError::io(dir, e)),
    };
    let mut frames = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| KittiError::io(dir, e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(stem) = name.strip_suffix(ext).and_then(|s| s.strip_suffix('.')) else {
            continue;
        };
        if !stem.is_empty()
            && stem.bytes().all(|b| b.is_ascii_digit())
            && let Ok(n) = stem.parse::<u32>()
        {
            frames.push(n);
        }
    }
    frames.sort_unstable();
    Ok(frames)
}

impl Dataset {
    pub fn new(root: impl Into<PathBuf>) -> Dataset {
        Dataset {
            root: root.into(),
            poses_at: None,
        }
    }

    /// The same dataset, its poses read from `at`.
    pub fn with_poses(mut self, at: PosesAt) -> Dataset {
        self.poses_at = Some(at);
        self
    }

    /// Opens an existing dataset: `ROOT/sequences` must be a directory.
    pub fn open(root: impl Into<PathBuf>) -> Result<Dataset> {
        let ds = Dataset::new(root);
        let dir = ds.sequences_dir();
        if !dir.is_dir() {
            return Err(KittiError::NotFound {
                path: ds.root.clone(),
                reason: "not a SemanticKITTI dataset: no `sequences/` directory".into(),
            });
        }
        Ok(ds)
    }

    pub fn sequences_dir(&self) -> PathBuf {
        self.root.join("sequences")
    }

    pub fn sequence_dir(&self, id: &str) -> PathBuf {
        self.sequences_dir().join(id)
    }

    /// Ids of the sequence directories present, sorted.
    pub fn sequence_ids(&self) -> Result<Vec<String>> {
        let dir = self.sequences_dir();
        let mut ids = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(|e| KittiError::io(&dir, e))? {
            let entry = entry.map_err(|e| KittiError::io(&dir, e))?;
            if entry.path().is_dir()
                && let Some(name) = entry.file_name().to_str()
                && !name.is_empty()
                && name.bytes().all(|b| b.is_ascii_digit())
            {
                ids.push(name.to_string());
            }
        }
        ids.sort();
        Ok(ids)
    }

    /// A sequence with scans: its `velodyne/` must hold at least one scan.
    pub fn sequence(&self, id: &str) -> Result<Sequence> {
        let dir = self.sequence_dir(id);
        if !dir.is_dir() {
            let have = self.sequence_ids().unwrap_or_default().join(", ");
            return Err(KittiError::NotFound {
                path: dir,
                reason: format!("sequence {id} does not exist (present: {have})"),
            });
        }
        let frames = list_frames(&dir.join("velodyne"), "bin")?;
        if frames.is_empty() {
            return Err(KittiError::NotFound {
                path: dir.join("velodyne"),
                reason: format!("sequence {id} has no scans (velodyne/NNNNNN.bin)"),
            });
        }
        Ok(Sequence {
            id: id.to_string(),
            dir,
            frames,
            poses_at: self.poses_at.clone(),
        })
    }

    /// `ROOT/sequences/XX/SUBDIR/NNNNNN.EXT`: where predictions
    /// (`predictions`, `label`) and scores (`scores`, `npy`) live.
    pub fn frame_path(&self, id: &str, subdir: &str, frame: u32, ext: &str) -> PathBuf {
        self.sequence_dir(id)
            .join(subdir)
            .join(frame_file_name(frame, ext))
    }
}

/// One sequence of a dataset and the frame numbers of its scans.
#[derive(Debug, Clone)]
pub struct Sequence {
    pub id: String,
    pub dir: PathBuf,
    pub frames: Vec<u32>,
    /// The dataset's [`Dataset::poses_at`].
    pub poses_at: Option<PosesAt>,
}

impl Sequence {
    pub fn scan_path(&self, frame: u32) -> PathBuf {
        self.dir
            .join("velodyne")
            .join(frame_file_name(frame, "bin"))
    }

    pub fn label_path(&self, frame: u32) -> PathBuf {
        self.dir
            .join("labels")
            .join(frame_file_name(frame, "label"))
    }

    /// The sequence's own `poses.txt`.
    pub fn own_poses_path(&self) -> PathBuf {
        self.dir.join("poses.txt")
    }

    /// Where its poses are read from: its own `poses.txt` or
    /// [`Sequence::poses_at`]'s.
    pub fn poses_path(&self) -> PathBuf {
        match &self.poses_at {
            None => self.own_poses_path(),
            Some(PosesAt::File(path)) => path.clone(),
            Some(PosesAt::Dir(root)) => root.join("sequences").join(&self.id).join("poses.txt"),
        }
    }

    /// The sequence's own `calib.txt`.
    pub fn own_calib_path(&self) -> PathBuf {
        self.dir.join("calib.txt")
    }

    /// The calibration its poses go with: beside poses kept in a `Dir`
    /// where there is one, else its own.
    pub fn calib_path(&self) -> PathBuf {
        if let Some(PosesAt::Dir(root)) = &self.poses_at {
            let beside = root.join("sequences").join(&self.id).join("calib.txt");
            if beside.exists() {
                return beside;
            }
        }
        self.dir.join("calib.txt")
    }

    pub fn times_path(&self) -> PathBuf {
        self.dir.join("times.txt")
    }

    pub fn has_labels(&self) -> bool {
        self.dir.join("labels").is_dir()
    }

    pub fn read_scan(&self, frame: u32) -> Result<Scan> {
        read_scan(&self.scan_path(frame))
    }

    /// Ground-truth labels, checked against the scan's point count.
    pub fn read_labels(&self, frame: u32, points: usize) -> Result<Vec<u32>> {
        read_labels(&self.label_path(frame), Some(points))
    }

    /// Poses and calibration; poses.txt must have a line for every scan
    /// (line number = frame number).
    /// Poses kept outside the dataset may go without a calibration
    /// (an identity `Tr`: the poses are then the LiDAR's own).
    pub fn poses(&self) -> Result<SequencePoses> {
        let path = self.poses_path();
        if !path.exists() {
            return Err(KittiError::MissingPoses {
                id: self.id.clone(),
                path,
            });
        }
        let calib_path = self.calib_path();
        let cam_from_velo = if self.poses_at.is_some() && !calib_path.exists() {
            DMat4::IDENTITY
        } else {
            read_calib(&calib_path)?.cam_from_velo()
        };
        let poses = read_poses(&path)?;
        let needed = *self.frames.last().unwrap() as usize + 1;
        if poses.len() < needed {
            return Err(KittiError::PoseCount {
                path,
                poses: poses.len(),
                scans: needed,
            });
        }
        Ok(SequencePoses::new(cam_from_velo, &poses))
    }
}
