//! Small helpers shared by the front ends.

use std::io::Write;
use std::path::Path;

/// Reads a whole file of at most `max` bytes. Only regular files: a device, FIFO or
/// directory (`/dev/zero` reads without end) is refused, and so is a file larger than
/// `max`, with the sizes in the message.
pub fn read_bounded(path: &Path, max: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind, Read};
    let f = std::fs::File::open(path)?;
    let meta = f.metadata()?;
    if !meta.is_file() {
        return Err(Error::new(ErrorKind::InvalidInput, "not a regular file (a device, FIFO or directory is not read)"));
    }
    if meta.len() > max {
        return Err(Error::new(ErrorKind::InvalidInput, format!("{} bytes, more than the limit of {max}", meta.len())));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    // `take` also bounds a file that grows while it is read.
    f.take(max + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(Error::new(ErrorKind::InvalidInput, format!("grew past the limit of {max} bytes while being read")));
    }
    Ok(bytes)
}

/// [`read_bounded`] as UTF-8 text.
pub fn read_text_bounded(path: &Path, max: u64) -> std::io::Result<String> {
    String::from_utf8(read_bounded(path, max)?).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, format!("not UTF-8 text: {e}")))
}

/// A file written in pieces that appears at its path only when complete: the bytes go to
/// a temp file in the same folder, which [`AtomicFile::commit`] syncs and renames over the
/// target; dropped uncommitted (an error on the way), the temp file is removed and the
/// target is untouched. A target that exists and is not a regular file is not replaced: a
/// character device or FIFO (`/dev/stdout`, a pipe) is written through, anything else (a
/// directory, a socket) is refused. A symbolic link is followed, so the file it names is
/// the one replaced.
pub struct AtomicFile {
    out: std::io::BufWriter<std::fs::File>,
    /// The temp file to rename, and the target; `None` when writing through.
    rename: Option<(std::path::PathBuf, std::path::PathBuf)>,
}

impl AtomicFile {
    /// Starts writing `path`.
    pub fn create(path: &Path) -> std::io::Result<AtomicFile> {
        use std::os::unix::fs::FileTypeExt;
        let target = match std::fs::metadata(path) {
            Ok(m) if m.file_type().is_char_device() || m.file_type().is_fifo() => {
                let f = std::fs::OpenOptions::new().write(true).open(path)?;
                return Ok(AtomicFile { out: std::io::BufWriter::new(f), rename: None });
            }
            Ok(m) if !m.is_file() => {
                return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, "exists and is not a regular file (refusing to replace it)"));
            }
            Ok(_) => std::fs::canonicalize(path)?,
            Err(_) => path.to_owned(),
        };
        let dir = target.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
        let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
        let f = std::fs::File::create(&tmp)?;
        Ok(AtomicFile { out: std::io::BufWriter::new(f), rename: Some((tmp, target)) })
    }

    /// Flushes, syncs and puts the file in place.
    pub fn commit(mut self) -> std::io::Result<()> {
        self.out.flush()?;
        if let Some((tmp, target)) = self.rename.take() {
            let done = self.out.get_ref().sync_all().and_then(|_| std::fs::rename(&tmp, &target));
            if done.is_err() {
                let _ = std::fs::remove_file(&tmp);
            }
            return done;
        }
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.out.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Some((tmp, _)) = self.rename.take() {
            let _ = std::fs::remove_file(tmp);
        }
    }
}

/// Writes `bytes` to `path` as one [`AtomicFile`]: a crash never leaves half a file, and a
/// device or FIFO target is written through, not replaced.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes)?;
    f.commit()
}

/// SplitMix64: a well-mixed 64-bit value from any input (used to derive seeds).
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of episode `i` of a run seeded with `run_seed` (SPEC §9).
pub fn episode_seed(run_seed: u64, i: u64) -> u64 {
    splitmix64(run_seed ^ splitmix64(i))
}

/// Lowercase hex sha256 of a file's bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    let d = sha2::Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}
