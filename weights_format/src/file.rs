//! Reading a whole file into aligned memory, and replacing a file atomically.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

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
/// before is left untouched; readers never see a half-written file.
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

#[cfg(unix)]
fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

// Windows cannot open a directory as a file; its rename is durable once it returns.
#[cfg(not(unix))]
fn sync_dir(_dir: &Path) -> io::Result<()> {
    Ok(())
}
