use std::io::Write;
use std::path::Path;

use crate::{KittiError, Result, atomic_write};

/// One LiDAR scan: coordinates in the Velodyne frame of that scan (metres)
/// and remission, one entry per point, in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scan {
    pub xyz: Vec<[f32; 3]>,
    pub remission: Vec<f32>,
}

impl Scan {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }

    /// Parses the raw `.bin` bytes: little-endian float32 `x y z remission`
    /// per point, no header. `path` is only used in errors.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Scan> {
        if !bytes.len().is_multiple_of(16) {
            return Err(KittiError::ScanSize {
                path: path.to_path_buf(),
                len: bytes.len() as u64,
            });
        }
        let n = bytes.len() / 16;
        let mut xyz = Vec::with_capacity(n);
        let mut remission = Vec::with_capacity(n);
        for (index, chunk) in bytes.chunks_exact(16).enumerate() {
            let f = |k: usize| f32::from_le_bytes(chunk[4 * k..4 * k + 4].try_into().unwrap());
            let p = [f(0), f(1), f(2), f(3)];
            if let Some(k) = p.iter().position(|v| !v.is_finite()) {
                return Err(KittiError::NonFinite {
                    path: path.to_path_buf(),
                    index,
                    what: format!("{} = {}", ["x", "y", "z", "remission"][k], p[k]),
                });
            }
            xyz.push([p[0], p[1], p[2]]);
            remission.push(p[3]);
        }
        Ok(Scan { xyz, remission })
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.len() * 16);
        for (p, r) in self.xyz.iter().zip(&self.remission) {
            for v in [p[0], p[1], p[2], *r] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }
}

pub fn read_scan(path: &Path) -> Result<Scan> {
    let bytes = crate::read_file(path)?;
    Scan::from_bytes(path, &bytes)
}

pub fn write_scan(path: &Path, scan: &Scan) -> Result<()> {
    assert_eq!(
        scan.xyz.len(),
        scan.remission.len(),
        "scan columns differ in length"
    );
    let bytes = scan.to_bytes();
    atomic_write(path, |w: &mut dyn Write| w.write_all(&bytes))
}
