//! Reading a whole file into aligned memory, and replacing a file atomically.

use std::collections::BTreeSet;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// A file's bytes in memory aligned to 8 bytes, so that the 64-byte-aligned tensors of an
/// `.adw` file can be viewed as `f32` or `u64` without a copy.
///
/// Bytes from `include_bytes!` are only 1-byte aligned; readers then fall back to copying.
/// To keep the zero-copy path for baked-in weights, align the static yourself:
///
/// ```
/// #[repr(C, align(64))]
/// struct Aligned<T: ?Sized>(T);
/// static MODEL: &Aligned<[u8]> = &Aligned(*b"\x89ADW..."); // or *include_bytes!("model.adw")
/// assert_eq!(MODEL.0.as_ptr() as usize % 64, 0);
/// ```
pub struct AlignedBytes {
    // u64 words give the 8-byte alignment; `len` trims the last word's padding.
    words: Vec<u64>,
    len: usize,
}

impl std::fmt::Debug for AlignedBytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AlignedBytes({} bytes)", self.len)
    }
}

impl AlignedBytes {
    /// Reads the whole file at `path`. Allocates the file's size as reported by the operating
    /// system, and fails if the file changes size while it is read.
    pub fn read(path: impl AsRef<Path>) -> io::Result<Self> {
        let mut f = File::open(path)?;
        let len = usize::try_from(f.metadata()?.len()).map_err(|_| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                "the file does not fit in memory",
            )
        })?;
        let mut words = vec![0u64; len.div_ceil(8)];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut words);
        f.read_exact(&mut bytes[..len])?;
        if f.read(&mut [0u8; 1])? != 0 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "the file grew while it was read",
            ));
        }
        Ok(AlignedBytes { words, len })
    }

    /// A copy of `bytes` in aligned memory.
    pub fn copy_from(bytes: &[u8]) -> Self {
        let mut words = vec![0u64; bytes.len().div_ceil(8)];
        bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        AlignedBytes {
            words,
            len: bytes.len(),
        }
    }

    /// The bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.words)[..self.len]
    }
}

/// Replaces the file at `path` with what `write` writes, atomically: the bytes go to a new
/// temporary file in the same directory, which is flushed to disk (fsync), renamed over
/// `path`, and then the directory is flushed so that the rename itself survives a power cut.
/// If `write` or any step fails, the temporary file is removed and whatever was at `path`
/// before is left untouched; readers never see a half-written file. The first write of a
/// process into a folder removes the temporaries that killed writers left there.
///
/// ```
/// let dir = std::env::temp_dir().join(format!("adw-doc-{}", std::process::id()));
/// std::fs::create_dir_all(&dir).unwrap();
/// let path = dir.join("notes.txt");
/// weights_format::write_atomic(&path, |w| w.write_all(b"first")).unwrap();
/// let failed = weights_format::write_atomic(&path, |w| {
///     w.write_all(b"half of the second")?;
///     Err(std::io::Error::other("disk full"))
/// });
/// assert!(failed.is_err());
/// assert_eq!(std::fs::read(&path).unwrap(), b"first");
/// # std::fs::remove_dir_all(&dir).unwrap();
/// ```
pub fn write_atomic(
    path: impl AsRef<Path>,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    let path = path.as_ref();
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let file_name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "the path names no file"))?;
    remove_stale_temporaries(&dir);
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(
        ".{}-{}.tmp",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let tmp = dir.join(tmp_name);
    let file = OpenOptions::new().write(true).create_new(true).open(&tmp)?;
    let result = (|| {
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)?;
        sync_dir(&dir)
    })();
    if result.is_err() {
        // Already renamed when only the directory sync failed; then there is nothing to remove.
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Removes from `dir` the temporaries of [`write_atomic`] whose writer no longer runs (one
/// killed between creating its temporary and renaming it), the first time this process
/// writes into `dir`. A temporary is `.<file>.<pid>-<n>.tmp`; only one whose process is known
/// to be gone is removed, so where that cannot be known nothing is.
fn remove_stale_temporaries(dir: &Path) {
    static CLEANED: Mutex<BTreeSet<PathBuf>> = Mutex::new(BTreeSet::new());
    let first = CLEANED
        .lock()
        .map(|mut cleaned| cleaned.insert(dir.to_path_buf()))
        .unwrap_or(false);
    if !first {
        return;
    }
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let writer = name.to_str().and_then(temporary_writer);
        if writer.is_some_and(|pid| pid != std::process::id() && process_is_gone(pid)) {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// The process id in the name of a temporary of [`write_atomic`], `.<file>.<pid>-<n>.tmp`.
fn temporary_writer(name: &str) -> Option<u32> {
    let stem = name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (file, tag) = stem.rsplit_once('.')?;
    let (pid, n) = tag.split_once('-')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if file.is_empty() || !digits(pid) || !digits(n) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` is known not to run: on Linux, it has no `/proc/<pid>` while `/proc`
/// is mounted.
#[cfg(target_os = "linux")]
fn process_is_gone(pid: u32) -> bool {
    Path::new("/proc/self").exists() && !Path::new(&format!("/proc/{pid}")).exists()
}

#[cfg(not(target_os = "linux"))]
fn process_is_gone(_pid: u32) -> bool {
    false
}

#[cfg(unix)]
fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

// Windows cannot open a directory as a file; its rename is durable once it returns.
#[cfg(not(unix))]
fn sync_dir(_dir: &Path) -> io::Result<()> {
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temporaries_are_recognised_by_their_name() {
        assert_eq!(temporary_writer(".last.adw.4242-7.tmp"), Some(4242));
        assert_eq!(temporary_writer(".a.b.c.1-0.tmp"), Some(1));
        for other in [
            "last.adw.4242-7.tmp",
            ".last.adw.4242-7",
            "..4242-7.tmp",
            ".last.adw.42x-7.tmp",
            ".last.adw.+42-7.tmp",
            ".last.adw.42-.tmp",
            ".last.adw.tmp",
        ] {
            assert_eq!(temporary_writer(other), None, "{other}");
        }
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn the_first_write_into_a_folder_removes_temporaries_of_dead_writers_only() {
        let dir = std::env::temp_dir().join(format!("adw-stale-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        // No process has an id above the kernel's limit of 2^22.
        let dead = dir.join(".last.adw.4999999-0.tmp");
        let alive = dir.join(format!(".last.adw.{}-99.tmp", std::process::id()));
        let init = dir.join(".best.adw.1-0.tmp");
        let unrelated = dir.join(".notes.tmp");
        for path in [&dead, &alive, &init, &unrelated] {
            fs::write(path, b"partial").unwrap();
        }
        write_atomic(dir.join("last.adw"), |w| w.write_all(b"whole")).unwrap();
        assert!(!dead.exists());
        assert!(alive.exists() && init.exists() && unrelated.exists());
        assert_eq!(fs::read(dir.join("last.adw")).unwrap(), b"whole");
        fs::remove_dir_all(&dir).unwrap();
    }
}
