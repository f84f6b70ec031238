use std::io::Read;
use std::path::Path;

use crate::{KittiError, Result};

/// The largest file any reader loads into memory: 1 GiB, about 67 million
/// points of a `.bin` (a 128-beam scan has a few hundred thousand). A file
/// claiming more (a sparse or corrupt file, a wrong path) is refused before
/// anything is allocated for it.
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// Reads a whole file, refusing one larger than `max_bytes` without
/// allocating it. The size is checked on the metadata and again while
/// reading, so a file that grows in between cannot slip past.
pub fn read_file_bounded(path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    let file = std::fs::File::open(path).map_err(|e| KittiError::io(path, e))?;
    let len = file.metadata().map_err(|e| KittiError::io(path, e))?.len();
    let too_big = |len: u64| KittiError::TooLarge {
        path: path.to_path_buf(),
        len,
        max: max_bytes,
    };
    if len > max_bytes {
        return Err(too_big(len));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| KittiError::io(path, e))?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// [`read_file_bounded`] with [`MAX_FILE_BYTES`].
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    read_file_bounded(path, MAX_FILE_BYTES)
}

/// A text file, bounded like [`read_file`]; invalid UTF-8 is an error.
pub fn read_text_file(path: &Path) -> Result<String> {
    let bytes = read_file(path)?;
    String::from_utf8(bytes).map_err(|e| KittiError::BadFormat {
        path: path.to_path_buf(),
        reason: format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
    })
}
