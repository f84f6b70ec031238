use std::fs;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::{KittiError, Result};

/// Writes a file so that readers see either the old content or the whole new
/// one: the bytes go to a temporary file beside the target, which is then
/// renamed over it. A crash leaves at most a `*.tmp` file, never a torn
/// output. Parent directories are created.
pub fn atomic_write(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    atomic_write_seekable(path, |w| write(w))
}

/// [`atomic_write`] for writers that seek back into what they wrote (an
/// MCAP file's summary offsets): `write` gets the buffered file itself.
pub fn atomic_write_seekable(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<fs::File>) -> std::io::Result<()>,
) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(dir) = dir {
        fs::create_dir_all(dir).map_err(|e| KittiError::io(dir, e))?;
    }
    let file_name = path
        .file_name()
        .ok_or_else(|| KittiError::BadArgument {
            path: path.to_path_buf(),
            reason: "not a file path".into(),
        })?
        .to_string_lossy();
    let tmp = path.with_file_name(format!(".{file_name}.{}.tmp", std::process::id()));
    let result = (|| {
        let file = fs::File::create(&tmp)?;
        let mut out = BufWriter::new(file);
        write(&mut out)?;
        let file = out.into_inner().map_err(|e| e.into_error())?;
        file.sync_data()?;
        fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(KittiError::io(path, e));
    }
    Ok(())
}

pub fn atomic_write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic_write(path, |w| w.write_all(bytes))
}
