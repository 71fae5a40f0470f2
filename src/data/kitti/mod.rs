//! KITTI 3D object labels and calibration (docs/method.md §8): parsing, validation and
//! writing, the labels in [`labels`] and the calibration files in [`calib`], both reporting
//! a [`DataError`] that names the file.
//!
//! Writing uses Rust's shortest round-trip float formatting, so that a written file reads back
//! bit-exactly; KITTI's own two-decimal files parse as well.

use std::io::Read as _;
use std::path::{Path, PathBuf};

pub mod calib;
pub mod labels;

pub use calib::{read_calib, write_calib, Calib, CalibFieldError};
pub use labels::{
    format_label_line, parse_label_line, parse_labels, read_labels, write_labels, LabelFieldError,
    Object,
};

/// Label and calibration files larger than this are refused before reading: the largest KITTI
/// label file is a few kilobytes, and a bounded read keeps a wrong path (a video, a device)
/// from exhausting memory.
pub const MAX_TEXT_FILE_BYTES: u64 = 16 << 20;
/// An error reading or writing a dataset file; every message names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// A file that the dataset needs does not exist.
    #[error("{}: {what} not found", path.display())]
    Missing {
        /// The path looked for.
        path: PathBuf,
        /// What the file was for, e.g. `calib file`.
        what: &'static str,
    },
    /// Reading or writing failed for another reason.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// A file is larger than the configured limit.
    #[error("{}: {size} bytes, more than the limit of {limit} bytes", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size in bytes.
        size: u64,
        /// The limit.
        limit: u64,
    },
    /// A text file is not UTF-8.
    #[error("{}: not UTF-8 text", path.display())]
    NotText {
        /// The file.
        path: PathBuf,
    },
    /// A malformed label line.
    #[error("{}:{line}: {error}", file.display())]
    Label {
        /// The label file.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        error: LabelFieldError,
    },
    /// A malformed calibration file.
    #[error("{}: {error}", file.display())]
    Calib {
        /// The calibration file.
        file: PathBuf,
        /// What is wrong.
        error: CalibFieldError,
    },
    /// A malformed split file line.
    #[error("{}:{line}: expected a frame id (letters, digits, `_` or `-`), found {text:?}", file.display())]
    SplitLine {
        /// The split file.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The line, shortened.
        text: String,
    },
    /// A dataset without a frame: an empty split file, or a folder without label files (and
    /// without images, where it has no labels).
    #[error("{}: the dataset has no frames", origin.display())]
    NoFrames {
        /// The split file, else the dataset's folder.
        origin: PathBuf,
    },
    /// A frame listed a second time in a split file that must list each frame once.
    #[error("{}:{line}: frame {id} is listed again (first on line {first_line}): this use of the split counts each frame once (only training may repeat a frame, to show it more often)", file.display())]
    RepeatedFrame {
        /// The split file.
        file: PathBuf,
        /// 1-based line number of the repeat.
        line: usize,
        /// The frame id.
        id: String,
        /// 1-based line number where the frame was first listed.
        first_line: usize,
    },
    /// An image whose header announces more pixels than allowed.
    #[error("{}: image is {width}x{height}, larger than the limit of {max_width}x{max_height}", path.display())]
    ImageTooLarge {
        /// The image file.
        path: PathBuf,
        /// Width from the header.
        width: u32,
        /// Height from the header.
        height: u32,
        /// Largest width allowed.
        max_width: u32,
        /// Largest height allowed.
        max_height: u32,
    },
    /// An image that does not decode (truncated, corrupt, not a PNG).
    #[error("{}: cannot decode image: {error}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        error: image::ImageError,
    },
    /// An image within the limits whose decoded pixels cannot be allocated.
    #[error(
        "{}: cannot allocate {} to decode a {width}x{height} image: not enough memory",
        path.display(), crate::network::memory::format_bytes(*bytes)
    )]
    ImageMemory {
        /// The image file.
        path: PathBuf,
        /// Width from the header.
        width: u32,
        /// Height from the header.
        height: u32,
        /// The bytes decoding it needs.
        bytes: u64,
    },
    /// More frames were bad (and skipped) than allowed, or every frame was.
    #[error(
        "{} of {total} frames are bad, more than the {:.3}% allowed (--max-bad-frames {max_fraction}): {first}",
        skipped, max_fraction * 100.0
    )]
    TooManyBadFrames {
        /// Frames skipped so far.
        skipped: usize,
        /// Frames in the dataset.
        total: usize,
        /// The fraction allowed.
        max_fraction: f64,
        /// The first skipped frames with their reasons.
        first: String,
    },
}

/// Shortens a line quoted in an error, so that a binary file does not flood the terminal.
pub(super) fn shorten(text: &str) -> String {
    const MAX: usize = 60;
    match text.char_indices().nth(MAX) {
        Some((i, _)) => format!("{}...", &text[..i]),
        None => text.to_string(),
    }
}

/// Reads a whole text file of at most [`MAX_TEXT_FILE_BYTES`], naming `what` if it is missing.
pub(crate) fn read_text(path: &Path, what: &'static str) -> Result<String, DataError> {
    let file = std::fs::File::open(path).map_err(|e| io_error(path, what, e))?;
    let mut bytes = Vec::new();
    // `take` bounds the read even where the metadata lies (pipes, /proc, growing files).
    file.take(MAX_TEXT_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| io_error(path, what, e))?;
    if bytes.len() as u64 > MAX_TEXT_FILE_BYTES {
        let size = std::fs::metadata(path).map_or(bytes.len() as u64, |m| m.len());
        return Err(DataError::TooLarge {
            path: path.to_path_buf(),
            size,
            limit: MAX_TEXT_FILE_BYTES,
        });
    }
    String::from_utf8(bytes).map_err(|_| DataError::NotText {
        path: path.to_path_buf(),
    })
}

/// Maps an I/O error to [`DataError::Missing`] when the file is absent, else [`DataError::Io`].
pub(crate) fn io_error(path: &Path, what: &'static str, e: std::io::Error) -> DataError {
    if e.kind() == std::io::ErrorKind::NotFound {
        DataError::Missing {
            path: path.to_path_buf(),
            what,
        }
    } else {
        DataError::Io {
            path: path.to_path_buf(),
            error: e,
        }
    }
}
