use std::io::Write;
use std::path::Path;

use crate::VizError;

/// An extra per-point property of a PLY file.
pub enum PlyProperty<'a> {
    /// `property uint NAME`
    U32(&'a str, &'a [u32]),
    /// `property float NAME`
    F32(&'a str, &'a [f32]),
}

impl PlyProperty<'_> {
    fn len(&self) -> usize {
        match self {
            PlyProperty::U32(_, v) => v.len(),
            PlyProperty::F32(_, v) => v.len(),
        }
    }
    fn name(&self) -> &str {
        match self {
            PlyProperty::U32(n, _) | PlyProperty::F32(n, _) => n,
        }
    }
}

/// A binary little-endian PLY point cloud: `x y z` (float), `red green
/// blue` (uchar), then `extra` properties, one vertex per point. Written
/// atomically. CloudCompare, MeshLab, Open3D and Blender read this layout.
pub fn write_ply(
    path: &Path,
    xyz: &[[f32; 3]],
    rgb: &[[u8; 3]],
    extra: &[PlyProperty],
) -> Result<(), VizError> {
    let n = xyz.len();
    if rgb.len() != n {
        return Err(VizError::Length {
            what: "colours".into(),
            found: rgb.len(),
            points: n,
        });
    }
    if let Some(p) = extra.iter().find(|p| p.len() != n) {
        return Err(VizError::Length {
            what: p.name().to_string(),
            found: p.len(),
            points: n,
        });
    }
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by p2net {}\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n",
        env!("CARGO_PKG_VERSION")
    );
    for p in extra {
        let ty = match p {
            PlyProperty::U32(..) => "uint",
            PlyProperty::F32(..) => "float",
        };
        header.push_str(&format!("property {ty} {}\n", p.name()));
    }
    header.push_str("end_header\n");
    p2net_kitti::atomic_write(path, |w: &mut dyn Write| {
        w.write_all(header.as_bytes())?;
        let mut row = Vec::with_capacity(15 + 4 * extra.len());
        for i in 0..n {
            row.clear();
            for v in xyz[i] {
                row.extend_from_slice(&v.to_le_bytes());
            }
            row.extend_from_slice(&rgb[i]);
            for p in extra {
                match p {
                    PlyProperty::U32(_, v) => row.extend_from_slice(&v[i].to_le_bytes()),
                    PlyProperty::F32(_, v) => row.extend_from_slice(&v[i].to_le_bytes()),
                }
            }
            w.write_all(&row)?;
        }
        Ok(())
    })?;
    Ok(())
}
