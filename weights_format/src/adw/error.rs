use std::io;
use std::path::{Path, PathBuf};

use crate::ShapeMismatch;

use super::FORMAT_VERSION;

/// Why an `.adw` file could not be read or written. Each message says what is wrong and, where
/// there is one, what to do about it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AdwError {
    /// An error in the file at `path`.
    #[error("{}: {error}", path.display())]
    InFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        error: Box<AdwError>,
    },
    /// The operating system refused to read or write `path`.
    #[error("cannot access `{}`: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: io::Error,
    },
    /// Writing to a stream failed.
    #[error("cannot write the .adw file: {0}")]
    Write(io::Error),
    /// The input has no bytes at all.
    #[error("the file is empty: expected an .adw weight file")]
    Empty,
    /// The first bytes are not the `.adw` magic.
    #[error(
        "not an .adw weight file: it starts with {found} instead of 89 41 44 57 0d 0a 1a 0a{hint}"
    )]
    NotAdw {
        /// The first bytes, in hex.
        found: String,
        /// A guess at what the file is instead, with the command that reads it.
        hint: &'static str,
    },
    /// The input ends inside the 16 bytes that every version of the format starts with.
    #[error(
        "the file is truncated: {len} bytes is fewer than the 16 that every .adw file starts with"
    )]
    TooShort {
        /// The input's length.
        len: usize,
    },
    /// The header length field is impossible or points past the end of the input.
    #[error(
        "the header length field says {header_len} bytes but the file has {len}: the file is \
         truncated or its header is corrupt"
    )]
    HeaderLength {
        /// The header length field.
        header_len: u64,
        /// The input's length.
        len: usize,
    },
    /// The header's CRC-32C does not match its bytes.
    #[error(
        "header checksum mismatch (stored {stored:#010x}, computed {computed:#010x}): the header \
         is corrupt; copy the file again or re-export the model"
    )]
    HeaderChecksum {
        /// The checksum in the file.
        stored: u32,
        /// The checksum of the bytes read.
        computed: u32,
    },
    /// The file uses a major version newer than this build reads.
    #[error(
        "the file was written by .adw format version {major}.{minor}; this build (weights_format \
         {}) reads up to {}.x: upgrade anchordist to a release that reads format {major} \
         (FORMAT.md, section Versions, lists them)",
        env!("CARGO_PKG_VERSION"), FORMAT_VERSION.0
    )]
    FutureVersion {
        /// The file's major version.
        major: u16,
        /// The file's minor version.
        minor: u16,
    },
    /// Major version 0 was never released.
    #[error("the file claims .adw format version 0.{minor}, which no release wrote or reads")]
    PreRelease {
        /// The file's minor version.
        minor: u16,
    },
    /// The file (of a newer minor version) uses a code this build does not know.
    #[error(
        "{what}, which this build does not know: the file is .adw format version {major}.{minor} \
         and this build reads {}.{} fully; upgrade anchordist to read it",
        FORMAT_VERSION.0, FORMAT_VERSION.1
    )]
    NewerFeature {
        /// The unknown code and where it is.
        what: String,
        /// The file's major version.
        major: u16,
        /// The file's minor version.
        minor: u16,
    },
    /// The header's checksum is right but its content breaks the format's rules, so the program
    /// that wrote the file is at fault.
    #[error(
        "malformed header at byte {at}: {what}; the header's checksum is right, so the program \
         that wrote the file broke the format: export the model again with anchordist"
    )]
    Malformed {
        /// Byte offset in the file.
        at: usize,
        /// What is wrong.
        what: String,
    },
    /// Two tensors share a name.
    #[error("two tensors are named `{name}`: tensor names must be unique")]
    DuplicateTensor {
        /// The shared name.
        name: String,
    },
    /// Two metadata entries share a key.
    #[error("two metadata entries are named `{key}`: keys must be unique")]
    DuplicateKey {
        /// The shared key.
        key: String,
    },
    /// A tensor's byte length in the tensor table is not `product(shape) * dtype size`.
    #[error("{0}, but the tensor table gives {found}", found = .0.found)]
    ShapeMismatch(ShapeMismatch),
    /// A tensor's data lies (partly) past the end of the input.
    #[error(
        "tensor `{name}`: data range {begin}..{end} is past the end of the file ({len} bytes): \
         the file is truncated"
    )]
    TensorPastEnd {
        /// Tensor name.
        name: String,
        /// First byte.
        begin: u64,
        /// One past the last byte (saturated on overflow).
        end: u64,
        /// The input's length.
        len: usize,
    },
    /// The input is shorter than the file length in the header.
    #[error("the file is truncated: its header says {recorded} bytes but only {len} are there")]
    Truncated {
        /// The length in the header.
        recorded: u64,
        /// The input's length.
        len: usize,
    },
    /// The input continues past the file length in the header.
    #[error(
        "{} bytes follow the end of the file recorded in its header ({recorded} bytes): something \
         was appended to it; cut it to {recorded} bytes",
        *len as u64 - recorded
    )]
    TrailingBytes {
        /// The length in the header.
        recorded: u64,
        /// The input's length.
        len: usize,
    },
    /// A tensor's data does not start at a multiple of 64 bytes.
    #[error("tensor `{name}` starts at byte {offset}, which is not a multiple of 64")]
    Misaligned {
        /// Tensor name.
        name: String,
        /// Its offset.
        offset: u64,
    },
    /// Two tensors' data ranges (or a tensor's and the header) overlap.
    #[error(
        "tensor `{name}` (bytes {begin}..{end}) overlaps {other} (which ends at byte {other_end})"
    )]
    Overlap {
        /// The later tensor.
        name: String,
        /// Its first byte.
        begin: u64,
        /// One past its last byte.
        end: u64,
        /// `` tensor `x` `` or `the header`.
        other: String,
        /// Where the earlier range ends.
        other_end: u64,
    },
    /// Bytes between two tensors are not accounted for by the layout rule.
    #[error(
        "tensor `{name}` starts at byte {offset}, but the layout puts it at {expected} (the first \
         multiple of 64 after the data before it)"
    )]
    Gap {
        /// Tensor name.
        name: String,
        /// Its offset.
        offset: u64,
        /// Where the layout rule puts it.
        expected: u64,
    },
    /// A padding byte between tensors is not zero.
    #[error("padding byte {at} is {value:#04x}, not zero: the file is corrupt")]
    NonzeroPadding {
        /// Byte offset in the file.
        at: usize,
        /// Its value.
        value: u8,
    },
    /// A tensor's data does not match its CRC-32C.
    #[error(
        "tensor `{name}`: data checksum mismatch (stored {stored:#010x}, computed \
         {computed:#010x}): the tensor's data is corrupt; copy the file again or re-export the model"
    )]
    DataChecksum {
        /// Tensor name.
        name: String,
        /// The checksum in the table.
        stored: u32,
        /// The checksum of the bytes read.
        computed: u32,
    },
    /// A field to be written exceeds what the format can hold.
    #[error("{what} is {len} bytes, more than the {limit} that an .adw {field} can hold")]
    TooLarge {
        /// The item, e.g. `` tensor `x`'s name ``.
        what: String,
        /// Its size.
        len: u64,
        /// The limit.
        limit: u64,
        /// The kind of field.
        field: &'static str,
    },
}

impl AdwError {
    /// Wraps a parse error with the path it came from.
    pub(crate) fn in_file(self, path: &Path) -> AdwError {
        AdwError::InFile {
            path: path.to_path_buf(),
            error: Box::new(self),
        }
    }
}
