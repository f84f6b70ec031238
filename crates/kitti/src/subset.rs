//! A frame subset of a sequence as a sequence of its own, so that every
//! command runs on part of a large dataset unchanged (`p2net subset`, and
//! `p2net demo --dataset` with `--frame-stride` / `--max-frames`).

use std::path::{Path, PathBuf};

use crate::{
    KittiError, Result, Sequence, frame_file_name, list_frames, read_poses, read_times,
    write_poses, write_times,
};

/// Which scans of a sequence to keep: every `stride`-th from the first, at
/// most `max_frames` of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSelection {
    pub stride: usize,
    pub max_frames: Option<usize>,
}

impl FrameSelection {
    pub const ALL: FrameSelection = FrameSelection {
        stride: 1,
        max_frames: None,
    };

    pub fn pick(&self, frames: &[u32]) -> Vec<u32> {
        frames
            .iter()
            .step_by(self.stride.max(1))
            .take(self.max_frames.unwrap_or(usize::MAX))
            .copied()
            .collect()
    }
}

/// Writes the sequence directory `out` holding `frames` of `seq`,
/// renumbered 0, 1, ...: `velodyne/` and `labels/` as symbolic links to the
/// source files (a subset of SemanticKITTI costs no disk), and the lines of
/// those frames of `poses.txt` and `times.txt`; `calib.txt` is linked. The
/// poses keep the source's world frame: alignment only uses
/// `T_t^-1 * T_u`, so the first kept scan need not be at identity. With a
/// stride S, "the previous frame" of the subset is S scans back.
///
/// `out` may hold an earlier subset (links only), which is replaced; a
/// directory with real scan files in it is refused, so that a wrong `--out`
/// cannot touch a dataset.
pub fn write_frame_subset(seq: &Sequence, frames: &[u32], out: &Path) -> Result<()> {
    if frames.is_empty() {
        return refuse(seq.dir.clone(), "no frames selected".into());
    }
    let src_dir = std::fs::canonicalize(&seq.dir).map_err(|e| KittiError::io(&seq.dir, e))?;
    if std::fs::canonicalize(out).is_ok_and(|o| o == src_dir) {
        return refuse(
            out.to_path_buf(),
            "the subset cannot replace its source".into(),
        );
    }
    for (sub, ext) in [("velodyne", "bin"), ("labels", "label")] {
        let dir = out.join(sub);
        for f in list_frames(&dir, ext)? {
            let path = dir.join(frame_file_name(f, ext));
            let meta = std::fs::symlink_metadata(&path).map_err(|e| KittiError::io(&path, e))?;
            if !meta.file_type().is_symlink() {
                return refuse(
                    path,
                    "is a file, not a link of an earlier subset: choose an empty output".into(),
                );
            }
            // Links beyond the new count would make the subset longer.
            if f as usize >= frames.len() {
                std::fs::remove_file(&path).map_err(|e| KittiError::io(&path, e))?;
            }
        }
    }
    let labels = seq.has_labels();
    for (i, &f) in frames.iter().enumerate() {
        let i = i as u32;
        link(
            &src_dir.join("velodyne").join(frame_file_name(f, "bin")),
            &out.join("velodyne").join(frame_file_name(i, "bin")),
        )?;
        if labels {
            link(
                &src_dir.join("labels").join(frame_file_name(f, "label")),
                &out.join("labels").join(frame_file_name(i, "label")),
            )?;
        }
    }
    if seq.poses_path().is_file() {
        let poses = read_poses(&seq.poses_path())?;
        let kept = lines_of(&seq.poses_path(), &poses, frames)?;
        write_poses(&out.join("poses.txt"), &kept)?;
    }
    if seq.times_path().is_file() {
        let times = read_times(&seq.times_path())?;
        let kept = lines_of(&seq.times_path(), &times, frames)?;
        write_times(&out.join("times.txt"), &kept)?;
    }
    if seq.calib_path().is_file() {
        link(&src_dir.join("calib.txt"), &out.join("calib.txt"))?;
    }
    Ok(())
}

/// The lines of `frames` (line number = scan number) of a per-scan file.
fn lines_of<T: Copy>(path: &Path, lines: &[T], frames: &[u32]) -> Result<Vec<T>> {
    frames
        .iter()
        .map(|&f| {
            lines
                .get(f as usize)
                .copied()
                .ok_or_else(|| KittiError::BadFormat {
                    path: path.to_path_buf(),
                    reason: format!("{} lines, no line for scan {f:06}", lines.len()),
                })
        })
        .collect()
}

fn refuse<T>(path: PathBuf, reason: String) -> Result<T> {
    Err(KittiError::BadArgument { path, reason })
}

/// `dst` becomes a symbolic link to `src`, atomically (a link beside it,
/// renamed over it), as the other outputs are written.
fn link(src: &Path, dst: &Path) -> Result<()> {
    if !src.is_file() {
        return Err(KittiError::NotFound {
            path: src.to_path_buf(),
            reason: "missing".into(),
        });
    }
    let dir = dst.parent().expect("a file in a sequence directory");
    std::fs::create_dir_all(dir).map_err(|e| KittiError::io(dir, e))?;
    let name = dst.file_name().expect("a file name").to_string_lossy();
    let tmp = dst.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    let result = symlink(src, &tmp).and_then(|()| std::fs::rename(&tmp, dst));
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(KittiError::io(dst, e));
    }
    Ok(())
}

#[cfg(unix)]
fn symlink(src: &Path, dst: &Path) -> std::io::Result<()> {
    std::os::unix::fs::symlink(src, dst)
}

// Elsewhere a copy: the same files, only bigger.
#[cfg(not(unix))]
fn symlink(src: &Path, dst: &Path) -> std::io::Result<()> {
    std::fs::copy(src, dst).map(|_| ())
}
