use std::fmt::Write as _;
use std::path::Path;

use glam::{DMat4, DVec4};

use crate::{KittiError, Result, atomic_write_bytes};

/// Parses `n` whitespace-separated finite floats.
fn parse_floats(text: &str, n: usize) -> std::result::Result<Vec<f64>, String> {
    let values: Vec<f64> = text
        .split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| format!("{t:?} is not a number"))
        })
        .collect::<std::result::Result<_, _>>()?;
    if values.len() != n {
        return Err(format!("expected {n} numbers, found {}", values.len()));
    }
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        return Err(format!("non-finite value {v}"));
    }
    Ok(values)
}

/// A row-major 3x4 `[R | t]` padded with `[0 0 0 1]`.
fn mat_from_3x4(v: &[f64]) -> DMat4 {
    DMat4::from_cols(
        DVec4::new(v[0], v[4], v[8], 0.0),
        DVec4::new(v[1], v[5], v[9], 0.0),
        DVec4::new(v[2], v[6], v[10], 0.0),
        DVec4::new(v[3], v[7], v[11], 1.0),
    )
}

fn mat_to_3x4(m: &DMat4) -> [f64; 12] {
    let mut out = [0.0; 12];
    for r in 0..3 {
        for c in 0..4 {
            out[r * 4 + c] = m.col(c)[r];
        }
    }
    out
}

fn push_row(out: &mut String, values: &[f64]) {
    for (k, v) in values.iter().enumerate() {
        if k > 0 {
            out.push(' ');
        }
        // `{:e}` prints the shortest exact representation: poses survive a
        // round trip bit for bit.
        write!(out, "{v:e}").unwrap();
    }
    out.push('\n');
}

/// Reads `poses.txt`: line i is `P_i`, the pose of cam0 at scan i in the
/// cam0 frame of scan 0 (`world_cam_from_cam_i`). Blank lines at the end
/// are allowed; anything else malformed is an error with its line number.
pub fn read_poses(path: &Path) -> Result<Vec<DMat4>> {
    let text = crate::read_text_file(path)?;
    let lines: Vec<&str> = text.lines().collect();
    let used = lines
        .iter()
        .rposition(|l| !l.trim().is_empty())
        .map_or(0, |i| i + 1);
    let mut poses = Vec::with_capacity(used);
    for (i, line) in lines[..used].iter().enumerate() {
        let values = parse_floats(line, 12).map_err(|msg| KittiError::Line {
            path: path.to_path_buf(),
            line: i + 1,
            msg,
        })?;
        poses.push(mat_from_3x4(&values));
    }
    Ok(poses)
}

pub fn write_poses(path: &Path, poses: &[DMat4]) -> Result<()> {
    let mut out = String::new();
    for p in poses {
        push_row(&mut out, &mat_to_3x4(p));
    }
    atomic_write_bytes(path, out.as_bytes())
}

/// Reads `times.txt`: one timestamp in seconds per scan.
pub fn read_times(path: &Path) -> Result<Vec<f64>> {
    let text = crate::read_text_file(path)?;
    let mut times = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v = parse_floats(line, 1).map_err(|msg| KittiError::Line {
            path: path.to_path_buf(),
            line: i + 1,
            msg,
        })?;
        times.push(v[0]);
    }
    Ok(times)
}

pub fn write_times(path: &Path, times: &[f64]) -> Result<()> {
    let mut out = String::new();
    for t in times {
        writeln!(out, "{t:e}").unwrap();
    }
    atomic_write_bytes(path, out.as_bytes())
}

/// `calib.txt`: every `KEY: 12 numbers` entry in file order. `Tr` (the
/// rigid transform from the Velodyne to the cam0 frame) must be present and
/// invertible.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    pub entries: Vec<(String, [f64; 12])>,
}

impl Calib {
    /// A calibration with only `Tr = cam_from_velo`, and camera matrices
    /// `P0..P3` from the given 3x4 rows.
    pub fn new(cam_from_velo: DMat4, projections: [[f64; 12]; 4]) -> Calib {
        let mut entries: Vec<(String, [f64; 12])> = projections
            .into_iter()
            .enumerate()
            .map(|(k, p)| (format!("P{k}"), p))
            .collect();
        entries.push(("Tr".into(), mat_to_3x4(&cam_from_velo)));
        Calib { entries }
    }

    /// The calibration of poses that are the LiDAR's own (a bag's, the
    /// odometry's without a `calib.txt`): `Tr` and the camera matrices
    /// (which such data has none of) the identity.
    pub fn identity() -> Calib {
        let p = mat_to_3x4(&DMat4::IDENTITY);
        Calib::new(DMat4::IDENTITY, [p; 4])
    }

    pub fn get(&self, key: &str) -> Option<&[f64; 12]> {
        self.entries.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    /// `Tr` as a 4x4: cam0 from velo.
    pub fn cam_from_velo(&self) -> DMat4 {
        mat_from_3x4(self.get("Tr").expect("read_calib checks that Tr exists"))
    }
}

pub fn read_calib(path: &Path) -> Result<Calib> {
    let text = crate::read_text_file(path)?;
    let mut entries = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let line_err = |msg: String| KittiError::Line {
            path: path.to_path_buf(),
            line: i + 1,
            msg,
        };
        let (key, rest) = line
            .split_once(':')
            .ok_or_else(|| line_err("expected `KEY: 12 numbers`".into()))?;
        let values =
            parse_floats(rest, 12).map_err(|m| line_err(format!("{}: {m}", key.trim())))?;
        entries.push((key.trim().to_string(), values.try_into().unwrap()));
    }
    let calib = Calib { entries };
    let tr = calib.get("Tr").ok_or_else(|| KittiError::Calib {
        path: path.to_path_buf(),
        msg: "no `Tr` entry (the Velodyne-to-camera transform)".into(),
    })?;
    let det = mat_from_3x4(tr).determinant();
    if det.abs() < 1e-9 {
        return Err(KittiError::Calib {
            path: path.to_path_buf(),
            msg: format!("`Tr` is not invertible (determinant {det:e})"),
        });
    }
    Ok(calib)
}

pub fn write_calib(path: &Path, calib: &Calib) -> Result<()> {
    let mut out = String::new();
    for (key, values) in &calib.entries {
        out.push_str(key);
        out.push_str(": ");
        push_row(&mut out, values);
    }
    atomic_write_bytes(path, out.as_bytes())
}

/// The poses of one sequence brought into Velodyne coordinates.
#[derive(Debug, Clone)]
pub struct SequencePoses {
    cam_from_velo: DMat4,
    velo_from_cam: DMat4,
    world_from_velo: Vec<DMat4>,
}

impl SequencePoses {
    /// `world_cam_from_cam[i]` is line i of `poses.txt`; `cam_from_velo` is `Tr`.
    pub fn new(cam_from_velo: DMat4, world_cam_from_cam: &[DMat4]) -> SequencePoses {
        let velo_from_cam = cam_from_velo.inverse();
        // T_i = Tr^-1 * P_i * Tr: velo_i -> cam_i -> cam_0 -> velo_0.
        let world_from_velo = world_cam_from_cam
            .iter()
            .map(|p| velo_from_cam * *p * cam_from_velo)
            .collect();
        SequencePoses {
            cam_from_velo,
            velo_from_cam,
            world_from_velo,
        }
    }

    pub fn len(&self) -> usize {
        self.world_from_velo.len()
    }

    pub fn is_empty(&self) -> bool {
        self.world_from_velo.is_empty()
    }

    pub fn cam_from_velo(&self) -> DMat4 {
        self.cam_from_velo
    }

    pub fn velo_from_cam(&self) -> DMat4 {
        self.velo_from_cam
    }

    /// Velodyne of scan i to Velodyne of scan 0.
    pub fn world_from_velo(&self, i: usize) -> DMat4 {
        self.world_from_velo[i]
    }

    /// Moves points of scan `u` into the Velodyne coordinates of scan `t`:
    /// `T_t^-1 * T_u`.
    pub fn velo_t_from_velo_u(&self, t: usize, u: usize) -> DMat4 {
        self.world_from_velo[t].inverse() * self.world_from_velo[u]
    }
}
