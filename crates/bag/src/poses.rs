//! Where each cloud's pose `world_from_velo` comes from (`--poses`).

use std::path::PathBuf;

use glam::DMat4;
use p2net_kitti::{Scan, SequencePoses, read_calib, read_poses};
use p2net_odometry::{Odometry, OdometryConfig};

use crate::info::BagInfo;
use crate::msg::Header;
use crate::tf::TfTree;
use crate::{BagError, Result, TransformMissing};

/// `--poses`: tf (the default), a `poses.txt`, or LiDAR odometry.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PoseSource {
    /// `/tf` and `/tf_static`: the transform from `fixed_frame` (the root
    /// of the cloud frame's tree when `None`) to each cloud's frame_id at
    /// its stamp.
    Tf { fixed_frame: Option<String> },
    /// A SemanticKITTI `poses.txt` (camera convention; `Tr` from a
    /// `calib.txt` beside it, the identity without one), line i for cloud
    /// message i.
    File(PathBuf),
    /// Poses estimated from the clouds themselves: `p2net-odometry`'s
    /// [`Odometry`] (KISS-ICP's method, its default parameters) over the
    /// finite points of each cloud in message order.
    Odometry,
}

impl Default for PoseSource {
    fn default() -> PoseSource {
        PoseSource::Tf { fixed_frame: None }
    }
}

/// The poses of one topic's clouds, in message order, as a dataset's:
/// tf's relative to the first cloud (its pose is the identity, as
/// SemanticKITTI's first scan), a file's as they are, so that `bag export`'s `poses.txt` and
/// `bag refine` give the refiner the very same matrices.
pub struct Poses {
    kind: PoseKind,
    path: PathBuf,
    topic: String,
    first_inverse: Option<DMat4>,
}

enum PoseKind {
    Tf {
        tree: TfTree,
        fixed_frame: Option<String>,
    },
    List(Vec<DMat4>),
    Odometry(Box<Odometry>),
}

impl Poses {
    /// Prepares `source` for the clouds of `topic` in the bag at `path`.
    /// This is the one place that turns a [`PoseSource`] into poses: the
    /// odometry goes here.
    pub fn open(source: &PoseSource, bag: &BagInfo, topic: &str) -> Result<Poses> {
        let path = bag.path.as_path();
        let kind = match source {
            PoseSource::Tf { fixed_frame } => {
                if let Some(msg) = &bag.tf_problem {
                    return Err(BagError::Tf {
                        path: path.to_path_buf(),
                        msg: msg.clone(),
                    });
                }
                let tree = bag.tf.clone();
                if tree.is_empty() {
                    return Err(BagError::Tf {
                        path: path.to_path_buf(),
                        msg: "no transforms on /tf or /tf_static (give --poses FILE)".into(),
                    });
                }
                PoseKind::Tf {
                    tree,
                    fixed_frame: fixed_frame.clone(),
                }
            }
            PoseSource::File(file) => {
                let calib = file.with_file_name("calib.txt");
                let cam_from_velo = if calib.is_file() {
                    read_calib(&calib)?.cam_from_velo()
                } else {
                    DMat4::IDENTITY
                };
                let poses = SequencePoses::new(cam_from_velo, &read_poses(file)?);
                PoseKind::List((0..poses.len()).map(|i| poses.world_from_velo(i)).collect())
            }
            PoseSource::Odometry => PoseKind::Odometry(Box::new(
                Odometry::new(OdometryConfig::default()).map_err(|err| BagError::Odometry {
                    path: path.to_path_buf(),
                    topic: topic.to_string(),
                    index: 0,
                    err,
                })?,
            )),
        };
        Ok(Poses {
            kind,
            path: path.to_path_buf(),
            topic: topic.to_string(),
            first_inverse: None,
        })
    }

    /// The pose of cloud message `index` (`header` its header, `scan` its
    /// points: what an odometry would need).
    pub fn world_from_velo(&mut self, index: u64, header: &Header, scan: &Scan) -> Result<DMat4> {
        let absolute = match &mut self.kind {
            PoseKind::Tf { tree, fixed_frame } => {
                let fixed = fixed_frame
                    .clone()
                    .unwrap_or_else(|| tree.root_of(&header.frame_id));
                tree.lookup(&fixed, &header.frame_id, header.stamp.nanoseconds())
                    .map_err(|msg| {
                        BagError::NoTransform(Box::new(TransformMissing {
                            path: self.path.clone(),
                            topic: self.topic.clone(),
                            index,
                            stamp: header.stamp.seconds(),
                            fixed_frame: fixed,
                            frame: header.frame_id.clone(),
                            msg,
                        }))
                    })?
            }
            PoseKind::Odometry(odometry) => {
                let what = format!("{}, message {index}", self.topic);
                // In the first cloud's frame already: used as it is.
                return odometry
                    .register(&scan.xyz, None, &what)
                    .map(|e| e.world_from_sensor)
                    .map_err(|err| BagError::Odometry {
                        path: self.path.clone(),
                        topic: self.topic.clone(),
                        index,
                        err,
                    });
            }
            PoseKind::List(list) => {
                *list
                    .get(index as usize)
                    .ok_or_else(|| BagError::PoseCount {
                        path: self.path.clone(),
                        topic: self.topic.clone(),
                        found: list.len(),
                        expected: index as usize + 1,
                    })?
            }
        };
        if matches!(self.kind, PoseKind::List(_)) {
            // Already a dataset's poses: used as they are.
            return Ok(absolute);
        }
        let first_inverse = *self.first_inverse.get_or_insert_with(|| absolute.inverse());
        Ok(if index == 0 {
            DMat4::IDENTITY
        } else {
            first_inverse * absolute
        })
    }
}
