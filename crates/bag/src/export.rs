//! `p2net bag export`: a topic's clouds as a SemanticKITTI sequence.

use std::path::{Path, PathBuf};

use p2net_kitti::{
    Calib, Dataset, frame_file_name, write_calib, write_poses, write_scan, write_times,
};

use crate::frames::{Item, decode, stream};
use crate::info::info;
use crate::poses::{PoseSource, Poses};
use crate::{Progress, Result};

#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// The PointCloud2 topic.
    pub topic: String,
    /// The dataset root: the sequence goes to `OUT/sequences/SEQUENCE/`.
    pub out: PathBuf,
    pub sequence: String,
    pub poses: PoseSource,
}

#[derive(Clone, Debug)]
pub struct ExportSummary {
    pub sequence_dir: PathBuf,
    pub frames: usize,
    /// Points written (NaN points are left out of the `.bin` files).
    pub points: usize,
    pub nan_points: usize,
    /// The bag ends in the middle of a record: the clouds before it were
    /// exported.
    pub truncated: bool,
}

/// Writes `velodyne/NNNNNN.bin` (x, y, z, intensity; the finite points,
/// in the cloud's order), `times.txt` (header stamps, seconds from the
/// first), `poses.txt` (relative to the first cloud) and `calib.txt`
/// (identity `Tr`) of `options.topic`'s clouds, one frame per message.
pub fn export(
    bag: &Path,
    options: &ExportOptions,
    progress: &mut dyn Progress,
) -> Result<ExportSummary> {
    let survey = info(bag)?;
    let topic = survey.cloud_topic(&options.topic)?;
    progress.set_total(topic.messages);
    let mut poses = Poses::open(&options.poses, &survey, &options.topic)?;
    let dataset = Dataset::new(&options.out);
    let dir = dataset.sequence_dir(&options.sequence);
    let mut times = Vec::new();
    let mut world_from_velo = Vec::new();
    let mut summary = ExportSummary {
        sequence_dir: dir.clone(),
        frames: 0,
        points: 0,
        nan_points: 0,
        truncated: false,
    };
    let mut first_stamp = None;
    summary.truncated = stream(bag, &options.topic, |item| {
        let Item::Cloud { index, message } = item else {
            return Ok(());
        };
        let (_, points) = decode(bag, &options.topic, index, &message.data)?;
        let scan = points.scan();
        world_from_velo.push(poses.world_from_velo(index, &points.header, &scan)?);
        let stamp = points.header.stamp.nanoseconds();
        let first = *first_stamp.get_or_insert(stamp);
        times.push((stamp - first) as f64 * 1e-9);
        write_scan(
            &dir.join("velodyne")
                .join(frame_file_name(index as u32, "bin")),
            &scan,
        )?;
        summary.frames += 1;
        summary.points += scan.len();
        summary.nan_points += points.len() - scan.len();
        progress.inc(1);
        Ok(())
    })?;
    write_times(&dir.join("times.txt"), &times)?;
    write_poses(&dir.join("poses.txt"), &world_from_velo)?;
    write_calib(&dir.join("calib.txt"), &Calib::identity())?;
    progress.finish();
    Ok(summary)
}
