use std::path::Path;

use crate::{KittiError, Result, atomic_write_bytes};

/// The raw SemanticKITTI class id: the low 16 bits of a label.
pub fn semantic_id(label: u32) -> u32 {
    label & 0xFFFF
}

/// The instance id: the high 16 bits of a label.
pub fn instance_id(label: u32) -> u32 {
    label >> 16
}

/// Reads a `.label` file (little-endian uint32 per point). With
/// `expected_points`, a count that differs from the scan is an error.
pub fn read_labels(path: &Path, expected_points: Option<usize>) -> Result<Vec<u32>> {
    let bytes = crate::read_file(path)?;
    if !bytes.len().is_multiple_of(4) {
        return Err(KittiError::LabelSize {
            path: path.to_path_buf(),
            len: bytes.len() as u64,
        });
    }
    let labels: Vec<u32> = bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    if let Some(expected) = expected_points
        && labels.len() != expected
    {
        return Err(KittiError::LabelCount {
            path: path.to_path_buf(),
            found: labels.len(),
            expected,
        });
    }
    Ok(labels)
}

pub fn write_labels(path: &Path, labels: &[u32]) -> Result<()> {
    let bytes: Vec<u8> = labels.iter().flat_map(|v| v.to_le_bytes()).collect();
    atomic_write_bytes(path, &bytes)
}
