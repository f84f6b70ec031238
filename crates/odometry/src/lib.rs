//! LiDAR odometry: the pose of each scan of a sequence from the scans
//! alone, by KISS-ICP's method (Vizzo et al., RA-L 2023), and the poses
//! of a sequence from wherever they come from ([`PoseSource`]).
//!
//! Per scan ([`Odometry::register`]): non-finite points dropped, ranges
//! outside `[min_range, max_range)` dropped, deskewing where per-point
//! times are given, two voxel downsamplings (0.5 v for the map, 1.5 v for
//! registration; v = max range / 100), a constant-velocity prediction,
//! point-to-point ICP with a Geman-McClure kernel against a voxel-hash
//! local map, with KISS-ICP's adaptive correspondence threshold. On top
//! of KISS-ICP: a residual check that flags a frame whose registration
//! failed and falls back to the prediction, and a flag for scans whose
//! geometry leaves a direction of translation unconstrained.

mod icp;
pub mod se3;
mod sequence;
mod voxel;

use std::time::Instant;

use glam::{DAffine3, DMat4, DVec3};

pub use icp::{
    IcpSettings, NO_MATCH, Registration, align_points_to_map, translation_observability,
};
pub use sequence::{
    FINGERPRINT_FILE, OdometryReport, PairError, PoseError, PoseProgress, PoseSource, Quiet,
    SequenceSummary, dataset_with_poses, ensure_cached, estimate_sequence, relative_errors,
    write_sequence_poses,
};
pub use voxel::{VoxelMap, voxel_downsample};

/// [`OdometryConfig::vertical_correction_deg`] for KITTI's scans.
pub const KITTI_VERTICAL_CORRECTION_DEG: f64 = 0.205;

/// The odometry's parameters. [`Default`] is KISS-ICP's for a 100 m
/// sensor; the checks are this crate's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryConfig {
    /// Points at this range (m) or beyond are dropped; the map keeps what
    /// is closer than this to the sensor.
    pub max_range: f64,
    /// Points at this range or closer are dropped.
    pub min_range: f64,
    /// The map's voxel size (m); `None`: `max_range / 100`.
    pub voxel_size: Option<f64>,
    pub max_points_per_voxel: usize,
    pub icp: IcpSettings,
    /// The adaptive threshold's value (m) before any motion was seen.
    pub initial_threshold: f64,
    /// Deviations of the prediction below this (m) do not update the
    /// adaptive threshold (the sensor standing still).
    pub min_motion: f64,
    /// Deskew scans that come with per-point times.
    pub deskew: bool,
    /// Raise every point's elevation by this angle (degrees) before
    /// anything else: KITTI's HDL-64 scans need 0.205 (IMLS-SLAM's
    /// correction of their intrinsic calibration, which KISS-ICP's KITTI
    /// reader applies; without it the ground is a shallow cone and the
    /// forward motion biased). 0 for any other sensor.
    pub vertical_correction_deg: f64,
    /// A scan with fewer usable points is not registered (flagged; the
    /// pose is the prediction).
    pub min_points: usize,
    /// A registration matching fewer than this share of its points within
    /// the threshold is a failure (flagged; the pose is the prediction).
    pub min_inlier_fraction: f64,
    /// A scan whose translation observability
    /// ([`translation_observability`]) is below this is flagged as
    /// degenerate (its pose is kept: it is ICP's best, but one direction
    /// is a guess).
    pub min_observability: f64,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        OdometryConfig {
            max_range: 100.0,
            min_range: 0.0,
            voxel_size: None,
            max_points_per_voxel: 20,
            icp: IcpSettings::default(),
            initial_threshold: 2.0,
            min_motion: 0.1,
            deskew: true,
            vertical_correction_deg: 0.0,
            min_points: 100,
            min_inlier_fraction: 0.3,
            min_observability: 0.01,
        }
    }
}

impl OdometryConfig {
    /// The defaults with KITTI's vertical-angle correction: for scans of
    /// the KITTI odometry benchmark (and so SemanticKITTI).
    pub fn kitti() -> OdometryConfig {
        OdometryConfig {
            vertical_correction_deg: KITTI_VERTICAL_CORRECTION_DEG,
            ..OdometryConfig::default()
        }
    }

    pub fn voxel_size(&self) -> f64 {
        self.voxel_size.unwrap_or(self.max_range / 100.0)
    }

    /// Refuses parameters no odometry can run with.
    pub fn check(&self) -> Result<(), OdometryError> {
        let bad = |what: &str, why: String| {
            Err(OdometryError::Config {
                what: what.to_string(),
                why,
            })
        };
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            return bad(
                "max_range",
                format!("{} is not a positive range", self.max_range),
            );
        }
        if !(self.min_range.is_finite() && (0.0..self.max_range).contains(&self.min_range)) {
            return bad(
                "min_range",
                format!("{} is not in [0, max_range)", self.min_range),
            );
        }
        let v = self.voxel_size();
        if !(v.is_finite() && v > 0.0) {
            return bad("voxel_size", format!("{v} is not a positive size"));
        }
        if !(1..=255).contains(&self.max_points_per_voxel) {
            return bad(
                "max_points_per_voxel",
                format!("{} is not in 1..=255", self.max_points_per_voxel),
            );
        }
        if self.icp.max_iterations == 0 {
            return bad("max_iterations", "0".into());
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum OdometryError {
    #[error("odometry parameter {what}: {why}")]
    Config { what: String, why: String },
    #[error("{what}: {points} points but {times} per-point times")]
    TimesLength {
        what: String,
        points: usize,
        times: usize,
    },
}

/// Why a frame's pose is not a plain ICP result. Each is reported with
/// the frame's number by the callers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameFlag {
    /// Fewer usable points than `min_points`: not registered, the pose is
    /// the constant-velocity prediction, the map unchanged.
    TooFewPoints { points: usize },
    /// The registration failed the residual check: the pose is the
    /// prediction, the map unchanged.
    Diverged { inlier_fraction: f64 },
    /// One direction of translation is unconstrained by the scan's
    /// surfaces (a flat plane, a tunnel): the pose along it is a guess.
    Degenerate { observability: f64 },
    /// ICP stopped at `max_iterations` before converging (its pose kept).
    NotConverged { iterations: usize },
    /// Three failures in a row: the map was restarted from this scan at
    /// the prediction (the trajectory's continuity across is a guess).
    MapRestarted,
}

impl std::fmt::Display for FrameFlag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameFlag::TooFewPoints { points } => write!(
                f,
                "only {points} usable points: not registered, pose predicted at constant velocity"
            ),
            FrameFlag::Diverged { inlier_fraction } => write!(
                f,
                "registration failed (only {:.1} % of points matched the map): pose predicted at constant velocity",
                100.0 * inlier_fraction
            ),
            FrameFlag::Degenerate { observability } => write!(
                f,
                "degenerate geometry (translation observability {observability:.4}): the pose along one direction is a guess"
            ),
            FrameFlag::NotConverged { iterations } => {
                write!(f, "ICP did not converge in {iterations} iterations")
            }
            FrameFlag::MapRestarted => {
                write!(f, "three failures in a row: the map was restarted here")
            }
        }
    }
}

/// One registered scan.
#[derive(Debug, Clone)]
pub struct FrameEstimate {
    /// The scan's pose in the frame of the first scan.
    pub world_from_sensor: DMat4,
    pub flags: Vec<FrameFlag>,
    /// Points given, and dropped as non-finite or out of range.
    pub points: usize,
    pub dropped_non_finite: usize,
    pub dropped_range: usize,
    /// Points used for registration (the 1.5 v downsampling).
    pub source_points: usize,
    pub inliers: usize,
    /// Mean distance (m) of the matched points at the last ICP iteration.
    pub mean_residual: f64,
    pub iterations: usize,
    /// The correspondence threshold used (3 sigma, m).
    pub threshold: f64,
    pub observability: f64,
    /// Where the time went, by part (`p2net bench`'s `odometry` stage
    /// times the whole call).
    pub times: OdometryTimes,
}

/// Seconds per part of [`Odometry::register`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OdometryTimes {
    /// Filtering, correcting and deskewing the points.
    pub preprocess: f64,
    /// The two voxel downsamplings.
    pub downsample: f64,
    /// ICP.
    pub registration: f64,
    /// The degeneracy check.
    pub observability: f64,
    /// Adding the scan to the map and dropping far voxels.
    pub map_update: f64,
}

impl OdometryTimes {
    pub fn total(&self) -> f64 {
        self.preprocess + self.downsample + self.registration + self.observability + self.map_update
    }
}

impl FrameEstimate {
    /// Whether the pose is the prediction, not a registration.
    pub fn fell_back(&self) -> bool {
        self.flags.iter().any(|f| {
            matches!(
                f,
                FrameFlag::TooFewPoints { .. } | FrameFlag::Diverged { .. }
            )
        })
    }
}

/// KISS-ICP's adaptive threshold: the RMS of the prediction's deviations
/// (translation plus the rotation's displacement at max range) over the
/// frames that moved.
#[derive(Debug, Clone, Copy)]
struct AdaptiveThreshold {
    sse: f64,
    samples: usize,
}

impl AdaptiveThreshold {
    fn new(initial: f64) -> Self {
        AdaptiveThreshold {
            sse: initial * initial,
            samples: 1,
        }
    }

    fn sigma(&self) -> f64 {
        (self.sse / self.samples as f64).sqrt()
    }

    fn update(&mut self, deviation: &DAffine3, max_range: f64, min_motion: f64) {
        let theta = se3::rotation_angle(deviation);
        let error = deviation.translation.length() + 2.0 * max_range * (theta / 2.0).sin();
        if error > min_motion {
            self.sse += error * error;
            self.samples += 1;
        }
    }
}

/// The odometry of one sequence, one scan at a time.
#[derive(Debug, Clone)]
pub struct Odometry {
    config: OdometryConfig,
    map: VoxelMap,
    threshold: AdaptiveThreshold,
    last_pose: DAffine3,
    last_delta: DAffine3,
    frames: usize,
    failures_in_a_row: usize,
}

/// Failures in a row after which the map restarts from the next scan.
const FAILURES_BEFORE_RESTART: usize = 3;

impl Odometry {
    pub fn new(config: OdometryConfig) -> Result<Odometry, OdometryError> {
        config.check()?;
        Ok(Odometry {
            config,
            map: VoxelMap::new(
                config.voxel_size(),
                config.max_points_per_voxel,
                config.max_range,
            ),
            threshold: AdaptiveThreshold::new(config.initial_threshold),
            last_pose: DAffine3::IDENTITY,
            last_delta: DAffine3::IDENTITY,
            frames: 0,
            failures_in_a_row: 0,
        })
    }

    pub fn config(&self) -> &OdometryConfig {
        &self.config
    }

    /// Forgets the map and the motion: the next scan is the first.
    pub fn reset(&mut self) {
        *self = Odometry::new(self.config).expect("checked at construction");
    }

    /// Scans registered since the last reset.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The last scan's pose (`world_from_sensor`; identity before any).
    pub fn pose(&self) -> DMat4 {
        DMat4::from(self.last_pose)
    }

    pub fn map(&self) -> &VoxelMap {
        &self.map
    }

    /// Registers the next scan (`xyz` in the sensor frame). `times`: per
    /// point acquisition times (any unit; only their order within the
    /// scan matters), used to deskew when the config says so. `what`
    /// names the scan in errors.
    pub fn register(
        &mut self,
        xyz: &[[f32; 3]],
        times: Option<&[f64]>,
        what: &str,
    ) -> Result<FrameEstimate, OdometryError> {
        if let Some(t) = times
            && t.len() != xyz.len()
        {
            return Err(OdometryError::TimesLength {
                what: what.to_string(),
                points: xyz.len(),
                times: t.len(),
            });
        }
        let cfg = self.config;
        let mut clock = Instant::now();
        let mut lap = || {
            let now = Instant::now();
            let s = (now - clock).as_secs_f64();
            clock = now;
            s
        };
        let mut spent = OdometryTimes::default();
        let (points, dropped_non_finite, dropped_range) = self.preprocess(xyz, times);
        spent.preprocess = lap();
        let v = cfg.voxel_size();
        // KISS-ICP's double downsampling: the map gets 0.5 v, ICP 1.5 v.
        let frame = voxel_downsample(&points, 0.5 * v);
        let source = voxel_downsample(&frame, 1.5 * v);
        spent.downsample = lap();
        let sigma = self.threshold.sigma();
        let prediction = self.last_pose * self.last_delta;
        let mut estimate = FrameEstimate {
            world_from_sensor: DMat4::from(prediction),
            flags: Vec::new(),
            points: xyz.len(),
            dropped_non_finite,
            dropped_range,
            source_points: source.len(),
            inliers: 0,
            mean_residual: 0.0,
            iterations: 0,
            threshold: 3.0 * sigma,
            observability: 0.0,
            times: OdometryTimes::default(),
        };
        let first = self.map.is_empty();
        let failed = if points.len() < cfg.min_points {
            estimate.flags.push(FrameFlag::TooFewPoints {
                points: points.len(),
            });
            true
        } else if first {
            false
        } else {
            let reg =
                align_points_to_map(&source, &self.map, prediction, 3.0 * sigma, sigma, cfg.icp);
            spent.registration = lap();
            estimate.inliers = reg.inliers;
            estimate.mean_residual = reg.mean_residual;
            estimate.iterations = reg.iterations;
            let fraction = reg.inliers as f64 / source.len().max(1) as f64;
            if fraction < cfg.min_inlier_fraction || !pose_is_finite(&reg.pose) {
                estimate.flags.push(FrameFlag::Diverged {
                    inlier_fraction: fraction,
                });
                true
            } else {
                if !reg.converged {
                    estimate.flags.push(FrameFlag::NotConverged {
                        iterations: reg.iterations,
                    });
                }
                estimate.observability = translation_observability(&self.map, &reg.matched_slots);
                spent.observability = lap();
                if estimate.observability < cfg.min_observability {
                    estimate.flags.push(FrameFlag::Degenerate {
                        observability: estimate.observability,
                    });
                }
                estimate.world_from_sensor = DMat4::from(reg.pose);
                false
            }
        };
        let new_pose = if failed {
            prediction
        } else {
            affine(&estimate.world_from_sensor)
        };
        if failed {
            self.failures_in_a_row += 1;
            if self.failures_in_a_row >= FAILURES_BEFORE_RESTART && points.len() >= cfg.min_points {
                // The map no longer describes what the sensor sees: start
                // a new one from this scan at the predicted pose.
                self.map.clear();
                self.update_map(&frame, &new_pose);
                self.failures_in_a_row = 0;
                estimate.flags.push(FrameFlag::MapRestarted);
            }
        } else {
            self.failures_in_a_row = 0;
            let deviation = prediction.inverse() * new_pose;
            if !first {
                self.threshold
                    .update(&deviation, cfg.max_range, cfg.min_motion);
            }
            self.update_map(&frame, &new_pose);
        }
        spent.map_update = lap();
        estimate.times = spent;
        self.last_delta = self.last_pose.inverse() * new_pose;
        self.last_pose = new_pose;
        self.frames += 1;
        Ok(estimate)
    }

    fn update_map(&mut self, frame: &[DVec3], pose: &DAffine3) {
        let world: Vec<DVec3> = frame.iter().map(|&p| pose.transform_point3(p)).collect();
        self.map.update(&world, pose.translation);
    }

    /// The scan's usable points: finite, deskewed (with times), within the
    /// range limits; and how many were dropped for each reason.
    fn preprocess(&self, xyz: &[[f32; 3]], times: Option<&[f64]>) -> (Vec<DVec3>, usize, usize) {
        let cfg = &self.config;
        let finite = |p: &[f32; 3]| p.iter().all(|v| v.is_finite());
        let deskew = times
            .filter(|_| cfg.deskew && self.frames > 0)
            .and_then(|t| {
                let (lo, hi) = t
                    .iter()
                    .zip(xyz)
                    .filter(|(v, p)| v.is_finite() && finite(p))
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (&v, _)| {
                        (lo.min(v), hi.max(v))
                    });
                (hi > lo).then_some((t, lo, hi))
            });
        let (upsilon, omega) = se3::log(&self.last_delta);
        let mut out = Vec::with_capacity(xyz.len());
        let (mut non_finite, mut range) = (0, 0);
        let (min2, max2) = (cfg.min_range * cfg.min_range, cfg.max_range * cfg.max_range);
        let (sin, cos) = cfg.vertical_correction_deg.to_radians().sin_cos();
        for (i, p) in xyz.iter().enumerate() {
            if !finite(p) {
                non_finite += 1;
                continue;
            }
            let mut q = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if sin != 0.0 {
                q = raise_elevation(q, sin, cos);
            }
            if let Some((t, lo, hi)) = deskew {
                if !t[i].is_finite() {
                    non_finite += 1;
                    continue;
                }
                // KISS-ICP deskews to the scan's end (s = 1): the motion
                // of the last scan, scaled to the point's time.
                let s = (t[i] - lo) / (hi - lo) - 1.0;
                q = se3::exp(upsilon * s, omega * s).transform_point3(q);
            }
            let r2 = q.length_squared();
            if r2 >= max2 || r2 <= min2 {
                range += 1;
                continue;
            }
            out.push(q);
        }
        (out, non_finite, range)
    }
}

/// `p` rotated by the angle of (`sin`, `cos`) about `p x z`: its
/// elevation raised by that angle, its azimuth and range unchanged.
fn raise_elevation(p: DVec3, sin: f64, cos: f64) -> DVec3 {
    let rxy = (p.x * p.x + p.y * p.y).sqrt();
    if rxy == 0.0 {
        return p;
    }
    // (p x z)/|p x z| x p = (-x z, -y z, x^2 + y^2) / rxy, orthogonal to p.
    p * cos + DVec3::new(-p.x * p.z, -p.y * p.z, rxy * rxy) * (sin / rxy)
}

fn pose_is_finite(p: &DAffine3) -> bool {
    p.to_cols_array().iter().all(|v| v.is_finite())
}

/// The rigid part of a pose matrix.
pub fn affine(m: &DMat4) -> DAffine3 {
    DAffine3::from_mat4(*m)
}
