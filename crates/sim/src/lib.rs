//! p2net-sim: a procedural urban LiDAR simulator that writes SemanticKITTI
//! sequences with ground truth.
//!
//! Every sequence is a drive through its own procedural street (seeded from
//! the dataset seed and the sequence id): roads with lane markings, parking
//! lanes, sidewalks behind a kerb, islands, verges, buildings, fences, trees,
//! bushes, poles, signs, parked vehicles and people, and moving cars,
//! cyclists and pedestrians, with an unlabelled far backdrop and clutter.
//! The default scene and sensor are tuned to real KITTI frames: class
//! shares within a factor of 2, ~115k points per frame, range and
//! remission deciles near the real ones (`tests/realism.rs` holds them to
//! `p2net_kitti::REAL_KITTI`). A spinning multi-beam LiDAR (HDL-64E-like by
//! default) is ray cast against it with parry3d's BVH, rays in parallel
//! with rayon.
//!
//! ```no_run
//! use p2net_sim::{SimConfig, simulate_dataset};
//! let cfg = SimConfig { frames: 20, seed: 7, ..SimConfig::default() };
//! let summary = simulate_dataset("out".as_ref(), &["00".into(), "01".into()], &cfg, |_| {}).unwrap();
//! println!("{:.1} frames/s", summary.frames_per_second());
//! ```

pub mod classes;
mod mesh;
mod rng;
mod scene;
mod sensor;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use glam::{DMat4, DQuat, EulerRot};
use p2net_kitti::{
    Calib, Dataset, KittiError, Scan, frame_file_name, list_frames, write_calib, write_labels,
    write_poses, write_scan, write_times,
};
use parry3d::partitioning::Bvh;

pub use rng::sequence_seed;

/// The most frames per sequence the simulator makes.
pub const MAX_FRAMES: usize = 20_000;
/// The most laser beams.
pub const MAX_BEAMS: usize = 512;
/// Firings per beam and revolution, least and most.
pub const AZIMUTH_STEPS: (usize, usize) = (8, 16_384);
/// The sensor's maximum range, least and most, in metres.
pub const MAX_RANGE_M: (f32, f32) = (5.0, 1000.0);

/// How the beams are spread over the vertical field of view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BeamLayout {
    /// Like the HDL-64E: the upper half of the beams densely over the top
    /// 38.5 % of the field of view, the lower half over the rest.
    TwoBlock,
    /// Evenly spaced (HDL-32E, VLP-16).
    Uniform,
}

/// Sensor and scene settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Frames per sequence.
    pub frames: usize,
    /// Dataset seed; each sequence's scene is seeded from (seed, sequence id).
    pub seed: u64,
    /// Laser beams (rows).
    pub beams: usize,
    /// Firings per beam and revolution (columns).
    pub azimuth_steps: usize,
    /// No returns beyond this range, metres.
    pub max_range: f32,
    /// Elevation of the top beam, degrees.
    pub fov_up_deg: f32,
    /// Elevation of the bottom beam, degrees.
    pub fov_down_deg: f32,
    /// Vertical spacing of the beams.
    pub beam_layout: BeamLayout,
    /// Standard deviation of the range noise, metres.
    pub range_noise_m: f32,
    /// Probability that a return is lost, before the range- and
    /// incidence-dependent losses.
    pub dropout: f32,
}

impl Default for SimConfig {
    /// HDL-64E-like: 64 beams from +2.0 to -24.8 degrees, 2048 azimuth
    /// steps, 120 m, 1.5 cm range noise; 40 frames, seed 0.
    fn default() -> Self {
        SimConfig {
            frames: 40,
            seed: 0,
            beams: 64,
            azimuth_steps: 2048,
            max_range: 120.0,
            fov_up_deg: 2.0,
            fov_down_deg: -24.8,
            beam_layout: BeamLayout::TwoBlock,
            range_noise_m: 0.015,
            dropout: 0.005,
        }
    }
}

impl SimConfig {
    /// A sensor with `beams` beams and the field of view of the Velodyne of
    /// that size: 64 (HDL-64E: +2.0 to -24.8 degrees, two blocks), 32
    /// (HDL-32E: +10.67 to -30.67, uniform), 16 (VLP-16: +15 to -15,
    /// uniform); other counts keep the HDL-64E's field of view, uniform.
    pub fn with_beams(self, beams: usize) -> SimConfig {
        let (up, down, layout) = match beams {
            64 => (2.0, -24.8, BeamLayout::TwoBlock),
            32 => (10.67, -30.67, BeamLayout::Uniform),
            16 => (15.0, -15.0, BeamLayout::Uniform),
            _ => (2.0, -24.8, BeamLayout::Uniform),
        };
        SimConfig {
            beams,
            fov_up_deg: up,
            fov_down_deg: down,
            beam_layout: layout,
            ..self
        }
    }

    /// Checks that every setting is in a range the simulator supports.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |msg: String| Err(SimError::Config(msg));
        if !(1..=MAX_FRAMES).contains(&self.frames) {
            return bad(format!(
                "frames must be 1..={MAX_FRAMES}, got {}",
                self.frames
            ));
        }
        if !(1..=MAX_BEAMS).contains(&self.beams) {
            return bad(format!("beams must be 1..={MAX_BEAMS}, got {}", self.beams));
        }
        let (lo, hi) = AZIMUTH_STEPS;
        if !(lo..=hi).contains(&self.azimuth_steps) {
            return bad(format!(
                "azimuth steps must be {lo}..={hi}, got {}",
                self.azimuth_steps
            ));
        }
        let (lo, hi) = MAX_RANGE_M;
        if !(self.max_range.is_finite() && self.max_range >= lo && self.max_range <= hi) {
            return bad(format!(
                "max range must be {lo}..={hi} m, got {}",
                self.max_range
            ));
        }
        let fov_ok = self.fov_up_deg.is_finite()
            && self.fov_down_deg.is_finite()
            && self.fov_up_deg <= 89.0
            && self.fov_down_deg >= -89.0
            && (self.fov_up_deg > self.fov_down_deg
                || (self.beams == 1 && self.fov_up_deg >= self.fov_down_deg));
        if !fov_ok {
            return bad(format!(
                "field of view must satisfy -89 <= down < up <= 89 degrees, got up {} down {}",
                self.fov_up_deg, self.fov_down_deg
            ));
        }
        if !(self.range_noise_m.is_finite() && (0.0..=1.0).contains(&self.range_noise_m)) {
            return bad(format!(
                "range noise must be 0..=1 m, got {}",
                self.range_noise_m
            ));
        }
        if !(self.dropout.is_finite() && (0.0..0.9).contains(&self.dropout)) {
            return bad(format!("dropout must be in [0, 0.9), got {}", self.dropout));
        }
        Ok(())
    }
}

/// What can go wrong while simulating.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid simulator setting: {0}")]
    Config(String),
    #[error("invalid sequence id {id:?}: {msg}")]
    SequenceId { id: String, msg: String },
    #[error("frame {frame} is out of range: the sequence has {frames} frames")]
    FrameOutOfRange { frame: usize, frames: usize },
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the writer thread failed: {0}")]
    Writer(String),
}

/// One simulated frame: the scan (Velodyne frame of this scan) and one
/// label per point (raw id in the low 16 bits, instance id in the high 16).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimFrame {
    pub scan: Scan,
    pub labels: Vec<u32>,
}

/// What was written for one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceSummary {
    pub id: String,
    pub frames: usize,
    pub points: u64,
    pub min_points: usize,
    pub max_points: usize,
    /// Points per raw semantic id.
    pub raw_counts: BTreeMap<u32, u64>,
    /// Seconds spent building the scene (mesh and BVH).
    pub build_seconds: f64,
    /// Seconds spent ray casting (all frames).
    pub scan_seconds: f64,
}

/// What `simulate_dataset` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSummary {
    pub sequences: Vec<SequenceSummary>,
    pub frames: usize,
    pub points: u64,
    /// Wall-clock seconds for everything (scene building, ray casting, writing).
    pub seconds: f64,
}

impl SimSummary {
    /// Frames per second, end to end (scene building and writing included).
    pub fn frames_per_second(&self) -> f64 {
        self.frames as f64 / self.seconds.max(1e-9)
    }

    /// Frames per second of the ray casting alone.
    pub fn scan_frames_per_second(&self) -> f64 {
        let s: f64 = self.sequences.iter().map(|s| s.scan_seconds).sum();
        self.frames as f64 / s.max(1e-9)
    }

    /// Points per raw semantic id over all sequences.
    pub fn raw_counts(&self) -> BTreeMap<u32, u64> {
        let mut out = BTreeMap::new();
        for s in &self.sequences {
            for (k, v) in &s.raw_counts {
                *out.entry(*k).or_insert(0) += v;
            }
        }
        out
    }
}

/// `Tr`: the Velodyne-to-cam0 transform written to every `calib.txt`. Like
/// KITTI's: the axis swap (velo x forward, y left, z up to cam x right,
/// y down, z forward), a rotation of a few tenths of a degree and an offset
/// of a few centimetres sideways and down, 29 cm back.
pub fn cam_from_velo() -> DMat4 {
    let axes = DMat4::from_cols_array(&[
        0.0, 0.0, 1.0, 0.0, //
        -1.0, 0.0, 0.0, 0.0, //
        0.0, -1.0, 0.0, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    ]);
    let tweak = DMat4::from_quat(DQuat::from_euler(EulerRot::ZYX, 0.0043, -0.0081, 0.0072));
    let mut tr = tweak * axes;
    tr.w_axis = glam::DVec4::new(-0.01198, -0.05404, -0.29220, 1.0);
    tr
}

/// KITTI's rectified projection matrices (sequence 00), for `calib.txt`.
const PROJECTIONS: [[f64; 12]; 4] = [
    [
        718.856, 0.0, 607.1928, 0.0, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0,
    ],
    [
        718.856, 0.0, 607.1928, -386.1448, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0,
    ],
    [
        718.856,
        0.0,
        607.1928,
        45.38225,
        0.0,
        718.856,
        185.2157,
        -0.1130887,
        0.0,
        0.0,
        1.0,
        0.003779761,
    ],
    [
        718.856,
        0.0,
        607.1928,
        -337.2877,
        0.0,
        718.856,
        185.2157,
        2.369057,
        0.0,
        0.0,
        1.0,
        0.004915215,
    ],
];

fn check_sequence_id(id: &str) -> Result<(), SimError> {
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
        return Err(SimError::SequenceId {
            id: id.to_string(),
            msg: "sequence ids are decimal digits, like 00 or 08".into(),
        });
    }
    Ok(())
}

/// The simulator of one sequence: its scene and sensor, built once; frames
/// are ray cast on demand.
pub struct SequenceSim {
    id: String,
    cfg: SimConfig,
    seed: u64,
    scene: scene::Scene,
    bvh: Bvh,
    dirs: Vec<glam::Vec3>,
    ego_t: Vec<f32>,
    build_seconds: f64,
}

impl SequenceSim {
    /// Builds the scene of sequence `id` (seeded from `cfg.seed` and `id`).
    pub fn new(cfg: &SimConfig, id: &str) -> Result<SequenceSim, SimError> {
        cfg.validate()?;
        check_sequence_id(id)?;
        let start = Instant::now();
        let seed = sequence_seed(cfg.seed, id);
        let scene = scene::Scene::generate(seed, cfg.frames);
        let bvh = scene.mesh.bvh();
        let dirs = sensor::ray_directions(cfg, seed);
        let ego_t = sensor::ego_ranges(&dirs);
        Ok(SequenceSim {
            id: id.to_string(),
            cfg: cfg.clone(),
            seed,
            scene,
            bvh,
            dirs,
            ego_t,
            build_seconds: start.elapsed().as_secs_f64(),
        })
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn frames(&self) -> usize {
        self.cfg.frames
    }

    /// Triangles of the static scene.
    pub fn triangles(&self) -> usize {
        self.scene.mesh.tris.len()
    }

    /// Moving things of the sequence.
    pub fn moving_things(&self) -> usize {
        self.scene.movers.len()
    }

    /// Ray casts frame `frame`.
    pub fn scan(&self, frame: usize) -> Result<SimFrame, SimError> {
        if frame >= self.cfg.frames {
            return Err(SimError::FrameOutOfRange {
                frame,
                frames: self.cfg.frames,
            });
        }
        let caster = sensor::Caster {
            cfg: &self.cfg,
            seed: self.seed,
            scene: &self.scene,
            bvh: &self.bvh,
            dirs: &self.dirs,
            ego_t: &self.ego_t,
        };
        let returns = caster.scan(frame);
        let mut out = SimFrame {
            scan: Scan {
                xyz: Vec::with_capacity(returns.len()),
                remission: Vec::with_capacity(returns.len()),
            },
            labels: Vec::with_capacity(returns.len()),
        };
        for r in returns {
            out.scan.xyz.push(r.xyz);
            out.scan.remission.push(r.remission);
            out.labels.push(r.label);
        }
        Ok(out)
    }

    /// `T_i`: the Velodyne frame of scan `frame` to that of scan 0.
    pub fn velo0_from_velo(&self, frame: usize) -> DMat4 {
        let w = &self.scene.world_from_velo;
        if frame == 0 {
            return DMat4::IDENTITY;
        }
        w[0].inverse() * w[frame]
    }

    /// The lines of `poses.txt`: `P_i = Tr T_i Tr^-1`, cam0 of scan i to
    /// cam0 of scan 0 (KITTI's camera convention).
    pub fn poses(&self) -> Vec<DMat4> {
        let tr = cam_from_velo();
        let tr_inv = tr.inverse();
        (0..self.cfg.frames)
            .map(|i| match i {
                0 => DMat4::IDENTITY,
                _ => tr * self.velo0_from_velo(i) * tr_inv,
            })
            .collect()
    }

    pub fn calib(&self) -> Calib {
        Calib::new(cam_from_velo(), PROJECTIONS)
    }

    /// 10 Hz timestamps.
    pub fn times(&self) -> Vec<f64> {
        (0..self.cfg.frames).map(|i| i as f64 * 0.1).collect()
    }

    /// Writes the sequence into `seq_dir` (`velodyne/`, `labels/`,
    /// `poses.txt`, `calib.txt`, `times.txt`), calling `progress` with the
    /// number of frames written so far. Scans left over from an earlier,
    /// longer run are removed so that the files pair up.
    pub fn write(
        &self,
        seq_dir: &Path,
        progress: &(dyn Fn(usize) + Sync),
    ) -> Result<SequenceSummary, SimError> {
        write_calib(&seq_dir.join("calib.txt"), &self.calib())?;
        write_poses(&seq_dir.join("poses.txt"), &self.poses())?;
        write_times(&seq_dir.join("times.txt"), &self.times())?;
        for (sub, ext) in [("velodyne", "bin"), ("labels", "label")] {
            let dir = seq_dir.join(sub);
            for f in list_frames(&dir, ext)? {
                if f as usize >= self.cfg.frames {
                    let path = dir.join(frame_file_name(f, ext));
                    std::fs::remove_file(&path).map_err(|source| SimError::Io { path, source })?;
                }
            }
        }

        let mut summary = SequenceSummary {
            id: self.id.clone(),
            frames: self.cfg.frames,
            points: 0,
            min_points: usize::MAX,
            max_points: 0,
            raw_counts: BTreeMap::new(),
            build_seconds: self.build_seconds,
            scan_seconds: 0.0,
        };
        std::thread::scope(|sc| -> Result<(), SimError> {
            let (tx, rx) = mpsc::sync_channel::<(usize, SimFrame)>(2);
            let writer = sc.spawn(move || -> Result<(), SimError> {
                for (f, frame) in rx {
                    let name = f as u32;
                    write_scan(
                        &seq_dir.join("velodyne").join(frame_file_name(name, "bin")),
                        &frame.scan,
                    )?;
                    write_labels(
                        &seq_dir.join("labels").join(frame_file_name(name, "label")),
                        &frame.labels,
                    )?;
                    progress(f + 1);
                }
                Ok(())
            });
            let mut result = Ok(());
            for f in 0..self.cfg.frames {
                let start = Instant::now();
                let frame = match self.scan(f) {
                    Ok(fr) => fr,
                    Err(e) => {
                        result = Err(e);
                        break;
                    }
                };
                summary.scan_seconds += start.elapsed().as_secs_f64();
                let n = frame.labels.len();
                summary.points += n as u64;
                summary.min_points = summary.min_points.min(n);
                summary.max_points = summary.max_points.max(n);
                for l in &frame.labels {
                    *summary
                        .raw_counts
                        .entry(p2net_kitti::semantic_id(*l))
                        .or_insert(0) += 1;
                }
                if tx.send((f, frame)).is_err() {
                    break; // the writer failed; its error is reported below
                }
            }
            drop(tx);
            let written = writer
                .join()
                .map_err(|_| SimError::Writer("it panicked".into()))?;
            written.and(result)
        })?;
        Ok(summary)
    }
}

/// Simulates `sequences` into `out_root/sequences/XX/`, one after the other.
/// `progress` is called with the total number of frames written so far.
pub fn simulate_dataset(
    out_root: &Path,
    sequences: &[String],
    cfg: &SimConfig,
    progress: impl Fn(usize) + Sync,
) -> Result<SimSummary, SimError> {
    cfg.validate()?;
    if sequences.is_empty() {
        return Err(SimError::Config("no sequences to simulate".into()));
    }
    for id in sequences {
        check_sequence_id(id)?;
    }
    let start = Instant::now();
    let dataset = Dataset::new(out_root);
    let mut out = SimSummary {
        sequences: Vec::new(),
        frames: 0,
        points: 0,
        seconds: 0.0,
    };
    for (k, id) in sequences.iter().enumerate() {
        let sim = SequenceSim::new(cfg, id)?;
        let base = k * cfg.frames;
        let summary = sim.write(&dataset.sequence_dir(id), &|f| progress(base + f))?;
        out.frames += summary.frames;
        out.points += summary.points;
        out.sequences.push(summary);
    }
    out.seconds = start.elapsed().as_secs_f64();
    Ok(out)
}
