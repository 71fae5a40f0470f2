//! Reading a whole file into aligned memory (an `.adw` file header first), and replacing a
//! file atomically.

use std::collections::BTreeSet;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use crate::{AdwError, AdwHeader};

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
    /// `len` zero bytes, or an error of kind [`io::ErrorKind::OutOfMemory`] naming the size
    /// when they cannot be allocated (sizes come from files, so this must not abort).
    fn zeroed(len: usize) -> io::Result<Self> {
        let mut words = Vec::new();
        words.try_reserve_exact(len.div_ceil(8)).map_err(|_| {
            io::Error::new(
                io::ErrorKind::OutOfMemory,
                format!("cannot allocate {len} bytes to read the file into"),
            )
        })?;
        words.resize(len.div_ceil(8), 0u64);
        Ok(AlignedBytes { words, len })
    }

    /// Reads the whole file at `path`. Allocates the file's size as reported by the operating
    /// system (an error, not an abort, when that cannot be had), and fails if the file changes
    /// size while it is read.
    pub fn read(path: impl AsRef<Path>) -> io::Result<Self> {
        let mut f = File::open(path)?;
        let len = file_len(&f)?;
        let mut bytes = Self::zeroed(len)?;
        bytes.fill_from(&mut f, 0)?;
        Ok(bytes)
    }

    /// Reads bytes `from..` of the buffer from `f`, then checks that `f` has nothing more.
    fn fill_from(&mut self, f: &mut File, from: usize) -> io::Result<()> {
        let len = self.len;
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut self.words);
        f.read_exact(&mut bytes[from..len])?;
        if f.read(&mut [0u8; 1])? != 0 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "the file grew while it was read",
            ));
        }
        Ok(())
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

/// The size of an open file, as an in-memory length.
fn file_len(f: &File) -> io::Result<usize> {
    usize::try_from(f.metadata()?.len()).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            "the file does not fit in memory",
        )
    })
}

/// Bytes read at first from an `.adw` file: enough for the preamble and the magic's hints,
/// and for a small header whole.
const FIRST_READ: usize = 4096;

/// An `.adw` file whose header has been read and checked, and whose tensor data has not: the
/// caller checks what the header declares (the configuration against the tensor table and the
/// file's size, say) before [`AdwFile::read_all`] allocates and reads the body. So a corrupt
/// or hostile file is refused after reading its first bytes, whatever its size.
///
/// ```
/// use anchordist_weights::{AdwFile, AdwReader, Tensor, WeightFile};
/// # let dir = std::env::temp_dir().join(format!("wf-adwfile-{}", std::process::id()));
/// # std::fs::create_dir_all(&dir).unwrap();
/// # let path = dir.join("model.adw");
/// let mut model = WeightFile::new("[net]\n");
/// model.tensors.push(Tensor::from_f32("b", vec![2], &[0.5, 1.5]).unwrap());
/// model.save(&path).unwrap();
///
/// let file = AdwFile::open(&path).unwrap(); // reads and checks the header only
/// let header = file.header();
/// assert_eq!(header.table().map(|t| t.shape.iter().product::<usize>()).sum::<usize>(), 2);
/// let bytes = file.read_all().unwrap(); // then the body
/// let reader = AdwReader::parse(bytes.as_bytes()).unwrap();
/// assert_eq!(reader.tensor("b").unwrap().to_f32().unwrap()[1], 1.5);
/// # std::fs::remove_dir_all(&dir).unwrap();
/// ```
#[derive(Debug)]
pub struct AdwFile {
    path: PathBuf,
    file: File,
    /// The file's first bytes: at least its header.
    head: Vec<u8>,
    len: usize,
}

impl AdwFile {
    /// Opens the file at `path` and reads and checks its header ([`AdwHeader::parse`]),
    /// reading no more than the header length its preamble records (or a few kilobytes when
    /// that is less). Errors name the path.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, AdwError> {
        let path = path.as_ref();
        let io_error = |source| AdwError::Io {
            path: path.to_path_buf(),
            error: source,
        };
        let mut file = File::open(path).map_err(io_error)?;
        let len = file_len(&file).map_err(io_error)?;
        let mut head = Vec::new();
        (&mut file)
            .take(FIRST_READ.min(len) as u64)
            .read_to_end(&mut head)
            .map_err(io_error)?;
        if head.len() >= 16 {
            let header_len = u32::from_le_bytes(head[12..16].try_into().expect("4 bytes")) as usize;
            // A header length past the file's end is refused by the parse below.
            if header_len > head.len() && header_len <= len {
                (&mut file)
                    .take((header_len - head.len()) as u64)
                    .read_to_end(&mut head)
                    .map_err(io_error)?;
            }
        }
        AdwHeader::parse(&head, len as u64).map_err(|e| e.in_file(path))?;
        Ok(AdwFile {
            path: path.to_path_buf(),
            file,
            head,
            len,
        })
    }

    /// The checked header.
    pub fn header(&self) -> AdwHeader<'_> {
        AdwHeader::parse(&self.head, self.len as u64).expect("checked by AdwFile::open")
    }

    /// The file's size in bytes.
    pub fn len(&self) -> u64 {
        self.len as u64
    }

    /// Whether the file is empty (never, once opened: an empty file has no header).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Reads the whole file into aligned memory, for [`crate::AdwReader::parse`], which
    /// checks the tensor data. The allocation is the size checked by [`AdwFile::open`];
    /// failing to get it is an error, as is a file that changed size.
    pub fn read_all(mut self) -> Result<AlignedBytes, AdwError> {
        let io_error = |source| AdwError::Io {
            path: self.path.clone(),
            error: source,
        };
        let mut bytes = AlignedBytes::zeroed(self.len).map_err(io_error)?;
        let have = self.head.len().min(self.len);
        bytemuck::cast_slice_mut::<u64, u8>(&mut bytes.words)[..have]
            .copy_from_slice(&self.head[..have]);
        self.head = Vec::new();
        bytes.fill_from(&mut self.file, have).map_err(io_error)?;
        Ok(bytes)
    }
}

/// Replaces the file at `path` with what `write` writes, atomically: the bytes go to a new
/// temporary file in the same directory, which is flushed to disk (fsync), renamed over
/// `path`, and then the directory is flushed so that the rename itself survives a power cut.
/// If `write` or any step fails, the temporary file is removed and whatever was at `path`
/// before is left untouched; readers never see a half-written file. The first write of a
/// process into a folder removes the temporaries that killed writers left there. A `path`
/// that is something other than a file (a device such as `/dev/null`, a pipe, a socket, a
/// folder) is refused before anything is written: the rename would replace it with a file.
/// A symbolic link is replaced, not followed.
///
/// ```
/// let dir = std::env::temp_dir().join(format!("adw-doc-{}", std::process::id()));
/// std::fs::create_dir_all(&dir).unwrap();
/// let path = dir.join("notes.txt");
/// anchordist_weights::write_atomic(&path, |w| w.write_all(b"first")).unwrap();
/// let failed = anchordist_weights::write_atomic(&path, |w| {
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
    match fs::symlink_metadata(path) {
        Ok(meta) if !meta.is_file() && !meta.file_type().is_symlink() => {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "it is not a regular file (a device, pipe, socket or folder), and replacing \
                 it with one is refused",
            ));
        }
        _ => {}
    }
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

    #[cfg(unix)]
    #[test]
    fn what_is_not_a_regular_file_is_not_replaced() {
        use std::os::unix::fs::FileTypeExt as _;
        let dir = std::env::temp_dir().join(format!("adw-special-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let socket = dir.join("socket");
        let _listener = std::os::unix::net::UnixListener::bind(&socket).unwrap();
        let e = write_atomic(&socket, |w| w.write_all(b"bytes")).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        assert!(fs::symlink_metadata(&socket)
            .unwrap()
            .file_type()
            .is_socket());
        let e = write_atomic(&dir, |w| w.write_all(b"bytes")).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        // Nothing but the socket: no temporary was made.
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 1);
        fs::remove_dir_all(&dir).unwrap();
    }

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
