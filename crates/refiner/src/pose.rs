//! Poses: KITTI's camera-frame poses as `world_from_velo`, and the check
//! that a pose is rigid.

use glam::DMat4;

use crate::{RefinerError, Result};

/// `world_from_velo` of a KITTI pose: `Tr^-1 * P * Tr` (FORMATS.md §6),
/// with `P` = `world_cam_from_cam` (a line of `poses.txt`) and `Tr` =
/// `cam_from_velo` (`calib.txt`).
pub fn world_from_velo_kitti(world_cam_from_cam: DMat4, cam_from_velo: DMat4) -> DMat4 {
    p2net_kitti::SequencePoses::new(cam_from_velo, &[world_cam_from_cam]).world_from_velo(0)
}

/// Largest deviation from a rotation that a pose may have: poses.txt holds
/// about 9 significant digits, so a real rotation is orthonormal to ~1e-8.
const RIGID_TOLERANCE: f64 = 1e-4;

/// Refuses a pose with non-finite entries, a last row other than
/// `[0 0 0 1]`, or a 3x3 part that is not a rotation.
pub fn check_rigid(what: &str, pose: &DMat4) -> Result<()> {
    let err = |msg: String| RefinerError::NotRigid {
        what: what.to_string(),
        msg,
    };
    let cols = pose.to_cols_array_2d();
    if cols.iter().flatten().any(|v| !v.is_finite()) {
        return Err(err("it has a non-finite entry".into()));
    }
    let last_row = [cols[0][3], cols[1][3], cols[2][3], cols[3][3]];
    if last_row
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > RIGID_TOLERANCE)
    {
        return Err(err(format!("last row is {last_row:?}, not [0, 0, 0, 1]")));
    }
    let r = glam::DMat3::from_mat4(*pose);
    let gram = r.transpose() * r;
    let dev = (gram - glam::DMat3::IDENTITY)
        .to_cols_array()
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if dev > RIGID_TOLERANCE {
        return Err(err(format!(
            "R^T R differs from the identity by {dev:.3e} (scaled or sheared)"
        )));
    }
    if r.determinant() < 0.0 {
        return Err(err("the rotation part is a reflection (det < 0)".into()));
    }
    Ok(())
}
