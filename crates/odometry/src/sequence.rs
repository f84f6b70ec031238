//! The poses of a SemanticKITTI-layout dataset from `--poses`: its own
//! `poses.txt`, another file or directory, or estimated by the odometry
//! and cached in the SemanticKITTI layout (so that the cache is itself a
//! `--poses DIR`).

use std::path::{Path, PathBuf};

use glam::{DAffine3, DMat4, DVec3};
use p2net_kitti::{
    Calib, Dataset, KittiError, PosesAt, Sequence, atomic_write_bytes, read_calib, write_calib,
    write_poses,
};

use crate::{FrameEstimate, FrameFlag, Odometry, OdometryConfig, OdometryError, se3};

/// Where a command takes each sequence's poses from (`--poses`).
#[derive(Debug, Clone, PartialEq)]
pub enum PoseSource {
    /// The sequences' own `poses.txt` and `calib.txt`.
    Dataset,
    /// Kept outside the dataset ([`PosesAt`]).
    At(PosesAt),
    /// Estimated from the scans.
    Odometry(OdometryConfig),
}

impl PoseSource {
    /// `--poses SPEC`: `odometry`, or a path (a directory or a file).
    pub fn parse(spec: &str) -> Result<PoseSource, PoseError> {
        if spec == "odometry" {
            return Ok(PoseSource::Odometry(OdometryConfig::default()));
        }
        let path = PathBuf::from(spec);
        if path.is_dir() {
            Ok(PoseSource::At(PosesAt::Dir(path)))
        } else if path.is_file() {
            Ok(PoseSource::At(PosesAt::File(path)))
        } else {
            Err(PoseError::BadSource {
                spec: spec.to_string(),
            })
        }
    }
}

/// What [`dataset_with_poses`] tells while it works.
pub trait PoseProgress {
    /// The odometry starts on sequence `id` (`frames` scans).
    fn start(&mut self, _id: &str, _frames: usize) {}
    /// `done` of the sequence's scans registered.
    fn advance(&mut self, _done: usize) {}
    /// The odometry of a sequence finished (not called for cached ones).
    fn finish(&mut self, _report: &OdometryReport) {}
}

/// Tells nothing.
pub struct Quiet;
impl PoseProgress for Quiet {}

/// `ds` reading the poses of sequences `ids` from `source`. With
/// [`PoseSource::Odometry`], the odometry runs on each sequence not
/// already in `cache` (or whose scans changed since) and writes its poses
/// there; the dataset then reads them from the cache.
pub fn dataset_with_poses(
    ds: &Dataset,
    ids: &[String],
    source: &PoseSource,
    cache: &Path,
    progress: &mut dyn PoseProgress,
) -> Result<Dataset, PoseError> {
    match source {
        PoseSource::Dataset => Ok(ds.clone()),
        PoseSource::At(at) => {
            if let (PosesAt::File(path), true) = (at, ids.len() > 1) {
                return Err(PoseError::FileForSeveral {
                    path: path.clone(),
                    count: ids.len(),
                });
            }
            Ok(ds.clone().with_poses(at.clone()))
        }
        PoseSource::Odometry(config) => {
            let mut own = ds.clone();
            own.poses_at = None;
            for id in ids {
                let seq = own.sequence(id)?;
                ensure_cached(&seq, *config, cache, progress)?;
            }
            Ok(own.with_poses(PosesAt::Dir(cache.to_path_buf())))
        }
    }
}

/// Runs the odometry on `seq` and writes its poses under `root` (the
/// SemanticKITTI layout), unless they are there from the same scans.
/// Refuses to write over poses it did not write (a dataset's own). Returns
/// the report when the odometry ran.
pub fn ensure_cached(
    seq: &Sequence,
    config: OdometryConfig,
    root: &Path,
    progress: &mut dyn PoseProgress,
) -> Result<Option<OdometryReport>, PoseError> {
    let dir = root.join("sequences").join(&seq.id);
    if same_dir(&dir, &seq.dir) {
        return Err(PoseError::WouldOverwrite {
            path: seq.own_poses_path(),
        });
    }
    let fingerprint = scans_fingerprint(seq, &config)?;
    let stamp = dir.join(FINGERPRINT_FILE);
    let poses = dir.join("poses.txt");
    if poses.exists() {
        match std::fs::read_to_string(&stamp) {
            Ok(f) if f == fingerprint => return Ok(None),
            Ok(_) => {}
            Err(_) => return Err(PoseError::WouldOverwrite { path: poses }),
        }
    }
    progress.start(&seq.id, seq.frames.len());
    let report = estimate_sequence(seq, config, &mut |done, _| progress.advance(done))?;
    let calib = if seq.own_calib_path().exists() {
        Some(read_calib(&seq.own_calib_path())?)
    } else {
        None
    };
    write_sequence_poses(root, &seq.id, &report.world_from_velo, calib.as_ref())?;
    atomic_write_bytes(&stamp, fingerprint.as_bytes())?;
    progress.finish(&report);
    Ok(Some(report))
}

#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    #[error("--poses {spec:?}: neither `odometry` nor an existing file or directory")]
    BadSource { spec: String },
    #[error(
        "{}: poses the odometry did not write (no {FINGERPRINT_FILE} beside them); it never overwrites a dataset's own poses: give another output directory",
        path.display()
    )]
    WouldOverwrite { path: PathBuf },
    #[error(
        "--poses {}: a poses file serves one sequence, but {count} were given; give a directory in the SemanticKITTI layout",
        path.display()
    )]
    FileForSeveral { path: PathBuf, count: usize },
    #[error("sequence {id}: no scans")]
    NoScans { id: String },
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error(transparent)]
    Odometry(#[from] OdometryError),
}

/// What the odometry of one sequence found.
#[derive(Debug, Clone)]
pub struct OdometryReport {
    pub id: String,
    /// `world_from_velo` for frame numbers `0..=last` (a frame number with
    /// no scan, in a strided subset, gets the previous scan's pose).
    pub world_from_velo: Vec<DMat4>,
    /// Each scan's estimate, by frame number.
    pub frames: Vec<(u32, FrameEstimate)>,
}

/// A sequence's odometry in a few numbers (`p2net odometry`'s summary).
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceSummary {
    pub frames: usize,
    /// Sum of the distances between consecutive scans' positions (m).
    pub path_length: f64,
    /// Mean over the registered frames of their mean ICP residual (m).
    pub mean_residual: f64,
    /// The flagged frames: frame number and why.
    pub flagged: Vec<(u32, FrameFlag)>,
    pub dropped_non_finite: usize,
}

impl SequenceSummary {
    /// Frames with at least one flag.
    pub fn flagged_frames(&self) -> usize {
        let mut frames: Vec<u32> = self.flagged.iter().map(|(f, _)| *f).collect();
        frames.dedup();
        frames.len()
    }
}

impl OdometryReport {
    pub fn summary(&self) -> SequenceSummary {
        let positions: Vec<DVec3> = self
            .frames
            .iter()
            .map(|(_, e)| e.world_from_sensor.w_axis.truncate())
            .collect();
        let path_length = positions.windows(2).map(|w| w[0].distance(w[1])).sum();
        let registered: Vec<f64> = self
            .frames
            .iter()
            .filter(|(_, e)| e.iterations > 0 && !e.fell_back())
            .map(|(_, e)| e.mean_residual)
            .collect();
        SequenceSummary {
            frames: self.frames.len(),
            path_length,
            mean_residual: if registered.is_empty() {
                0.0
            } else {
                registered.iter().sum::<f64>() / registered.len() as f64
            },
            flagged: self
                .frames
                .iter()
                .flat_map(|(f, e)| e.flags.iter().map(move |&flag| (*f, flag)))
                .collect(),
            dropped_non_finite: self.frames.iter().map(|(_, e)| e.dropped_non_finite).sum(),
        }
    }
}

/// Runs the odometry over every scan of `seq`; `progress(done, total)`
/// after each. Scans are read one at a time (memory does not grow with
/// the sequence).
pub fn estimate_sequence(
    seq: &Sequence,
    config: OdometryConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<OdometryReport, PoseError> {
    let Some(&last) = seq.frames.last() else {
        return Err(PoseError::NoScans { id: seq.id.clone() });
    };
    let mut odometry = Odometry::new(config)?;
    let mut frames = Vec::with_capacity(seq.frames.len());
    let total = seq.frames.len();
    // The next scan is read while this one is registered.
    std::thread::scope(|scope| -> Result<(), PoseError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        scope.spawn(move || {
            for &frame in &seq.frames {
                let scan = seq.read_scan(frame);
                let failed = scan.is_err();
                if tx.send((frame, scan)).is_err() || failed {
                    return;
                }
            }
        });
        for (frame, scan) in rx {
            let scan = scan?;
            let what = format!("sequence {} frame {frame}", seq.id);
            let estimate = odometry.register(&scan.xyz, None, &what)?;
            frames.push((frame, estimate));
            progress(frames.len(), total);
        }
        Ok(())
    })?;
    let mut world_from_velo = Vec::with_capacity(last as usize + 1);
    let mut next = frames.iter().peekable();
    let mut current = DMat4::IDENTITY;
    for f in 0..=last {
        if let Some((_, e)) = next.next_if(|(n, _)| *n == f) {
            current = e.world_from_sensor;
        }
        world_from_velo.push(current);
    }
    Ok(OdometryReport {
        id: seq.id.clone(),
        world_from_velo,
        frames,
    })
}

/// Writes `root/sequences/ID/poses.txt` in the SemanticKITTI convention
/// (camera frame through `calib`'s `Tr`: `P = Tr W Tr^-1`) and its
/// `calib.txt` (`calib`, or an identity `Tr` without one). Returns the
/// directory.
pub fn write_sequence_poses(
    root: &Path,
    id: &str,
    world_from_velo: &[DMat4],
    calib: Option<&Calib>,
) -> Result<PathBuf, KittiError> {
    // The atomic writes below create the directory.
    let dir = root.join("sequences").join(id);
    let tr = calib.map_or(DMat4::IDENTITY, Calib::cam_from_velo);
    let velo_from_cam = tr.inverse();
    let cam: Vec<DMat4> = world_from_velo
        .iter()
        .map(|w| tr * *w * velo_from_cam)
        .collect();
    let identity;
    let calib = match calib {
        Some(c) => c,
        None => {
            identity = Calib::identity();
            &identity
        }
    };
    write_calib(&dir.join("calib.txt"), calib)?;
    write_poses(&dir.join("poses.txt"), &cam)?;
    Ok(dir)
}

/// What the poses of a cache were estimated from: the scans (frame
/// numbers, file sizes and modification times) and the configuration. A
/// changed scan or setting makes the cache stale.
fn scans_fingerprint(seq: &Sequence, config: &OdometryConfig) -> Result<String, KittiError> {
    let mut out = format!("p2net odometry cache v1\n{config:?}\n");
    for &f in &seq.frames {
        let path = seq.scan_path(f);
        let meta = std::fs::metadata(&path).map_err(|err| KittiError::Io {
            path: path.clone(),
            err,
        })?;
        let mtime = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        out.push_str(&format!("{f} {} {mtime}\n", meta.len()));
    }
    Ok(out)
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// Beside a cache's `poses.txt`: what it was estimated from.
pub const FINGERPRINT_FILE: &str = "odometry-scans.txt";

/// The error of one consecutive pair's relative motion against a
/// reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairError {
    /// Translation error (m).
    pub translation: f64,
    /// Rotation error (degrees).
    pub rotation_deg: f64,
}

/// Per consecutive pair (t, t+1): the error of `inv(E_t) E_t+1` against
/// `inv(R_t) R_t+1` (KITTI's relative pose error at a distance of one
/// frame).
pub fn relative_errors(estimate: &[DMat4], reference: &[DMat4]) -> Vec<PairError> {
    let rel =
        |p: &[DMat4], t: usize| DAffine3::from_mat4(p[t]).inverse() * DAffine3::from_mat4(p[t + 1]);
    (0..estimate.len().min(reference.len()).saturating_sub(1))
        .map(|t| {
            let err = rel(reference, t).inverse() * rel(estimate, t);
            PairError {
                translation: err.translation.length(),
                rotation_deg: se3::rotation_angle(&err).to_degrees(),
            }
        })
        .collect()
}
