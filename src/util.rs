//! Small helpers shared by the front ends.

use std::io::Write;
use std::path::Path;

/// `O_NONBLOCK` (open(2)): a FIFO opened for reading with it returns at once instead of
/// waiting for a writer, so its type can be checked on the open descriptor. Its value is
/// 0o4000 on the Linux ABIs BGE builds for (x86, ARM, RISC-V, PowerPC), 4 on macOS.
#[cfg(all(target_os = "linux", not(any(target_arch = "mips", target_arch = "mips64", target_arch = "sparc", target_arch = "sparc64"))))]
const O_NONBLOCK: Option<i32> = Some(0o4000);
#[cfg(target_os = "macos")]
const O_NONBLOCK: Option<i32> = Some(4);
#[cfg(not(any(
    all(target_os = "linux", not(any(target_arch = "mips", target_arch = "mips64", target_arch = "sparc", target_arch = "sparc64"))),
    target_os = "macos"
)))]
const O_NONBLOCK: Option<i32> = None;

/// What kind of file a metadata describes, for a message ("a FIFO", "a directory").
fn file_kind(m: &std::fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = m.file_type();
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO (named pipe)"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_file() {
        "a regular file"
    } else {
        "not a regular file"
    }
}

fn not_regular(m: &std::fs::Metadata) -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{}, not a regular file: not read (BGE reads only regular files)", file_kind(m)))
}

/// Opens a regular file for reading, and only that: a FIFO, device, socket or directory is
/// refused without blocking (a FIFO with no writer would hang a plain open, `/dev/zero`
/// reads without end). The file is opened with `O_NONBLOCK` and its type checked on the
/// open descriptor, so it cannot be swapped between the check and the read; the path is
/// also checked before the open, which is what refuses a FIFO where `O_NONBLOCK` is unknown.
pub fn open_regular(path: &Path) -> std::io::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    let before = std::fs::metadata(path)?;
    if !before.is_file() {
        return Err(not_regular(&before));
    }
    let mut o = std::fs::OpenOptions::new();
    o.read(true);
    if let Some(flag) = O_NONBLOCK {
        o.custom_flags(flag);
    }
    let f = o.open(path)?;
    let meta = f.metadata()?;
    if !meta.is_file() {
        return Err(not_regular(&meta));
    }
    Ok(f)
}

/// Reads a whole file of at most `max` bytes. Only regular files ([`open_regular`]): a
/// device, FIFO or directory is refused, and so is a file larger than `max`, with the
/// sizes in the message.
pub fn read_bounded(path: &Path, max: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind, Read};
    let f = open_regular(path)?;
    let meta = f.metadata()?;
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

/// A new file in `dir` named `.NAME.RANDOM.tmp`, created with `O_CREAT | O_EXCL`
/// (`create_new`): the name is not predictable (64 bits from a keyed SipHash of the time,
/// the process and a counter; std seeds its keys from the OS), and a file or symbolic link
/// already at it is never opened or followed: another name is drawn instead.
fn create_temp_beside(dir: &Path, name: &str) -> std::io::Result<(std::path::PathBuf, std::fs::File)> {
    use std::hash::{BuildHasher, Hasher};
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let mut last = None;
    for _ in 0..32 {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u128(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0));
        h.write_u32(std::process::id());
        h.write_u64(COUNTER.fetch_add(1, Ordering::Relaxed));
        let tmp = dir.join(format!(".{name}.{:016x}.tmp", h.finish()));
        match std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("no free temp file name")))
}

/// A file written in pieces that appears at its path only when complete: the bytes go to
/// a new temp file in the same folder (an unpredictable name, created exclusively: see
/// [`create_temp_beside`]), which [`AtomicFile::commit`] syncs and renames over the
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
        let (tmp, f) = create_temp_beside(dir, &name)?;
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

/// Checks now, before a long run, that [`AtomicFile::create`] on `path` will succeed later:
/// the target is not a directory or socket, its folder exists and a file can be created in
/// it (a temp file is created and removed). Nothing at `path` is touched.
pub fn check_output(path: &Path) -> std::io::Result<()> {
    drop(AtomicFile::create(path)?);
    Ok(())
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

/// `text` (read from a file: a level's name, a model's metadata) made safe to print to a
/// terminal: control characters (C0, DEL, C1: ESC, CR, LF, BS…) and the bidirectional
/// overrides that reorder what is shown are written as Rust escapes (`\u{1b}`, `\n`);
/// the rest is unchanged. A backslash is doubled only when the text needs any escape, so
/// clean text prints as it is.
pub fn printable(text: &str) -> std::borrow::Cow<'_, str> {
    let bad = |c: char| c.is_control() || matches!(c, '\u{200e}' | '\u{200f}' | '\u{202a}'..='\u{202e}' | '\u{2066}'..='\u{2069}');
    if !text.chars().any(bad) {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 8);
    for c in text.chars() {
        if bad(c) || c == '\\' {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    std::borrow::Cow::Owned(out)
}

/// An I/O error on `path` as a message naming it: a full file system is "no space left on
/// PATH", an exceeded quota "disk quota exceeded on PATH"; anything else is "PATH: error".
pub fn io_message(path: &Path, e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::StorageFull => format!("no space left on {} (the file system is full)", path.display()),
        std::io::ErrorKind::QuotaExceeded => format!("disk quota exceeded on {}", path.display()),
        _ => format!("{}: {e}", path.display()),
    }
}

/// Whether two paths name the same file: the same device and inode when both exist (a
/// hard link, a symbolic link, `./a` and `a`), else the same canonical folder and name.
pub fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    if let (Ok(x), Ok(y)) = (std::fs::metadata(a), std::fs::metadata(b)) {
        return x.dev() == y.dev() && x.ino() == y.ino();
    }
    let place = |p: &Path| {
        let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        Some((std::fs::canonicalize(dir).ok()?, p.file_name()?.to_owned()))
    };
    matches!((place(a), place(b)), (Some(x), Some(y)) if x == y)
}

/// Refuses a command whose output file is one of its inputs or another of its outputs
/// (`bge eval LEVEL --json LEVEL` would overwrite the level): `inputs` and `outputs` are
/// `(what, path)` pairs, named in the message.
pub fn check_distinct_outputs(inputs: &[(&str, &Path)], outputs: &[(&str, &Path)]) -> Result<(), String> {
    for (i, (what, out)) in outputs.iter().enumerate() {
        for (other, p) in inputs.iter().chain(&outputs[..i]) {
            if same_file(out, p) {
                return Err(format!("{what} {} is the same file as {other} {}: refusing to overwrite it", out.display(), p.display()));
            }
        }
    }
    Ok(())
}
