//! Darknet `.weights` files: a small header, then every layer's parameters as one flat stream
//! of little-endian `f32`, in layer order, with nothing in between.
//!
//! # Header
//!
//! | bytes | field |
//! | --- | --- |
//! | 0..4 | `major`, i32 |
//! | 4..8 | `minor`, i32 |
//! | 8..12 | `revision`, i32 |
//! | 12..20 or 12..16 | `seen` (images seen in training): u64 if `major * 10 + minor >= 2` and `major < 1000` and `minor < 1000`, else u32 |
//!
//! So version 0.1 files have a 16-byte header and 0.2 and 1.0 files (Darknet's and the AlexeyAB
//! fork's current writers) a 20-byte one. A `major` or `minor` above 1000 also tells Darknet
//! that connected layers were stored transposed ([`DarknetHeader::transposed`]).
//!
//! # Parameter order
//!
//! The file does not name or size anything: the `.cfg` gives the sizes, and a mismatch shows
//! only as running out of floats ([`DarknetError::RanOut`]) or having some left
//! ([`DarknetError::Leftover`]). Per layer, in `.cfg` order:
//!
//! - `[convolutional]` with `n` filters, `c` input channels, `groups` groups and a `size` x
//!   `size` kernel: `biases[n]`; then, only if `batch_normalize=1`, `scales[n]`,
//!   `rolling_mean[n]`, `rolling_variance[n]`; then `weights[n][c / groups][size][size]`. With
//!   batch normalisation the biases are the normalisation's shift (beta).
//! - `[connected]` with `inputs` and `outputs`: `biases[outputs]`,
//!   `weights[outputs][inputs]` (`[inputs][outputs]` if transposed), then with
//!   `batch_normalize=1` `scales`, `rolling_mean`, `rolling_variance`, each `[outputs]`.
//! - `[maxpool]`, `[avgpool]`, `[reorg]`, `[route]`, `[softmax]`, `[region]`, `[cost]`: no
//!   parameters.
//!
//! Files such as `darknet19_448.conv.23` hold only the first layers of their `.cfg`: read that
//! many layers and stop; the leftover check then applies to the partial set.

use crate::cursor::Cursor;

/// The fields before the float stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DarknetHeader {
    /// Major version.
    pub major: i32,
    /// Minor version.
    pub minor: i32,
    /// Revision.
    pub revision: i32,
    /// Images seen in training.
    pub seen: u64,
}

impl DarknetHeader {
    /// Whether `seen` is stored in 8 bytes (versions 0.2 and later).
    pub fn seen_is_u64(&self) -> bool {
        let (major, minor) = (i64::from(self.major), i64::from(self.minor));
        major * 10 + minor >= 2 && major < 1000 && minor < 1000
    }

    /// Whether connected layers' weights are stored `[inputs][outputs]` (Darknet's `transpose`,
    /// set by a major or minor version above 1000).
    pub fn transposed(&self) -> bool {
        self.major > 1000 || self.minor > 1000
    }

    /// The header's size in bytes: 20, or 16 for files before version 0.2.
    pub fn byte_len(&self) -> usize {
        if self.seen_is_u64() {
            20
        } else {
            16
        }
    }

    /// Reads the header from a file's first bytes (20 are enough; more are ignored), so that
    /// the size of the stream can be checked against a `.cfg` before the file is read.
    pub fn parse(bytes: &[u8]) -> Result<Self, DarknetError> {
        let mut c = Cursor::new(bytes, 0, bytes.len());
        let short = |needed| DarknetError::TooShort {
            len: bytes.len(),
            needed,
        };
        let word = |c: &mut Cursor<'_>| c.array().map(i32::from_le_bytes);
        let (Some(major), Some(minor), Some(revision)) = (word(&mut c), word(&mut c), word(&mut c))
        else {
            return Err(short(16));
        };
        if major < 0 || minor < 0 || revision < 0 {
            return Err(DarknetError::NotDarknet {
                major,
                minor,
                revision,
            });
        }
        let mut header = DarknetHeader {
            major,
            minor,
            revision,
            seen: 0,
        };
        header.seen = if header.seen_is_u64() {
            c.u64().ok_or_else(|| short(20))?
        } else {
            u64::from(c.u32().ok_or_else(|| short(16))?)
        };
        Ok(header)
    }

    /// Floats that follow this header in a file of `file_len` bytes; an error unless they are
    /// a whole number.
    pub fn floats_after(&self, file_len: u64) -> Result<u64, DarknetError> {
        let len = file_len.saturating_sub(self.byte_len() as u64);
        if !len.is_multiple_of(4) {
            return Err(DarknetError::PartialFloat {
                len: usize::try_from(len).unwrap_or(usize::MAX),
            });
        }
        Ok(len / 4)
    }
}

/// Why a Darknet weights file could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DarknetError {
    /// The input ends inside the header.
    #[error("the file is {len} bytes, too short for a Darknet .weights header ({needed} bytes)")]
    TooShort {
        /// The input's length.
        len: usize,
        /// The header's length.
        needed: usize,
    },
    /// A version field is negative, which no Darknet writes.
    #[error(
        "the header's version {major}.{minor}.{revision} is negative: this is not a Darknet \
         .weights file"
    )]
    NotDarknet {
        /// Major version.
        major: i32,
        /// Minor version.
        minor: i32,
        /// Revision.
        revision: i32,
    },
    /// The bytes after the header are not a whole number of floats.
    #[error(
        "the {len} bytes after the header are not a whole number of 4-byte floats: the file is \
         truncated or not a Darknet .weights file"
    )]
    PartialFloat {
        /// Bytes after the header.
        len: usize,
    },
    /// More floats were asked for than the file has left.
    #[error(
        "darknet weights ended after {available} of {needed} floats: the file does not match the \
         cfg"
    )]
    RanOut {
        /// Floats in the file.
        available: usize,
        /// Floats needed up to and including this request (saturated on overflow).
        needed: usize,
    },
    /// `seen` does not fit in the 4 bytes that a header before version 0.2 gives it.
    #[error(
        "seen = {seen} does not fit in the 4-byte field of a version {major}.{minor} header: \
         write version 0.2 or later"
    )]
    SeenTooLarge {
        /// The value.
        seen: u64,
        /// Major version.
        major: i32,
        /// Minor version.
        minor: i32,
    },
    /// Floats remain after the last layer.
    #[error(
        "{leftover} of the file's {total} floats are left over after the last layer: the file \
         does not match the cfg"
    )]
    Leftover {
        /// Unread floats.
        leftover: usize,
        /// Floats in the file.
        total: usize,
    },
}

/// A parsed header and a cursor over the float stream that hands out the next `n` floats.
///
/// ```
/// use anchordist_weights::DarknetWeights;
/// let mut file = Vec::new();
/// for v in [0i32, 2, 0] { file.extend(v.to_le_bytes()); }
/// file.extend(32u64.to_le_bytes()); // seen
/// for v in [0.5f32, 1.0, 2.0] { file.extend(v.to_le_bytes()); }
///
/// let mut w = DarknetWeights::parse(&file).unwrap();
/// assert_eq!(w.header().seen, 32);
/// assert_eq!(w.take(2).unwrap(), [0.5, 1.0]);
/// assert!(w.take(2).is_err()); // "darknet weights ended after 3 of 4 floats: ..."
/// assert_eq!(w.take(1).unwrap(), [2.0]);
/// w.finish().unwrap();
/// ```
#[derive(Clone, Debug)]
pub struct DarknetWeights<'a> {
    header: DarknetHeader,
    floats: &'a [u8],
    consumed: usize,
}

impl<'a> DarknetWeights<'a> {
    /// Reads the header and checks that a whole number of floats follows.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, DarknetError> {
        let header = DarknetHeader::parse(bytes)?;
        header.floats_after(bytes.len() as u64)?;
        Ok(DarknetWeights {
            header,
            floats: &bytes[header.byte_len()..],
            consumed: 0,
        })
    }

    /// The header.
    pub fn header(&self) -> &DarknetHeader {
        &self.header
    }

    /// Floats in the whole stream.
    pub fn total(&self) -> usize {
        self.floats.len() / 4
    }

    /// Floats handed out so far.
    pub fn consumed(&self) -> usize {
        self.consumed
    }

    /// Floats not yet handed out.
    pub fn remaining(&self) -> usize {
        self.total() - self.consumed
    }

    /// Fills `out` with the next `out.len()` floats; on running out, fails without consuming
    /// anything.
    pub fn read_into(&mut self, out: &mut [f32]) -> Result<(), DarknetError> {
        let bytes = self.next_bytes(out.len())?;
        for (o, c) in out.iter_mut().zip(bytes.chunks_exact(4)) {
            *o = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        }
        Ok(())
    }

    /// The next `n` floats; on running out, fails without consuming anything (and without
    /// allocating, whatever `n` is).
    pub fn take(&mut self, n: usize) -> Result<Vec<f32>, DarknetError> {
        let bytes = self.next_bytes(n)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    /// Succeeds if every float has been handed out.
    pub fn finish(self) -> Result<(), DarknetError> {
        match self.remaining() {
            0 => Ok(()),
            leftover => Err(DarknetError::Leftover {
                leftover,
                total: self.total(),
            }),
        }
    }

    fn next_bytes(&mut self, n: usize) -> Result<&'a [u8], DarknetError> {
        if n > self.remaining() {
            return Err(DarknetError::RanOut {
                available: self.total(),
                needed: self.consumed.saturating_add(n),
            });
        }
        let start = self.consumed * 4;
        self.consumed += n;
        Ok(&self.floats[start..start + n * 4])
    }
}

/// A Darknet `.weights` file: `header` (with `seen` in 4 or 8 bytes as its version says), then
/// `floats`. anchordist does not export to Darknet; this builds files for tests and fuzz seeds.
///
/// ```
/// use anchordist_weights::{darknet, DarknetHeader, DarknetWeights};
/// let header = DarknetHeader { major: 0, minor: 1, revision: 0, seen: 64 };
/// let bytes = darknet::to_bytes(&header, &[1.0, 2.0]).unwrap();
/// assert_eq!(bytes.len(), 16 + 8); // version 0.1: a 4-byte `seen`
/// assert_eq!(DarknetWeights::parse(&bytes).unwrap().header(), &header);
/// ```
pub fn to_bytes(header: &DarknetHeader, floats: &[f32]) -> Result<Vec<u8>, DarknetError> {
    let &DarknetHeader {
        major,
        minor,
        revision,
        seen,
    } = header;
    if major < 0 || minor < 0 || revision < 0 {
        return Err(DarknetError::NotDarknet {
            major,
            minor,
            revision,
        });
    }
    let mut out = Vec::with_capacity(header.byte_len() + 4 * floats.len());
    for v in [major, minor, revision] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    if header.seen_is_u64() {
        out.extend_from_slice(&seen.to_le_bytes());
    } else {
        let seen =
            u32::try_from(seen).map_err(|_| DarknetError::SeenTooLarge { seen, major, minor })?;
        out.extend_from_slice(&seen.to_le_bytes());
    }
    for v in floats {
        out.extend_from_slice(&v.to_le_bytes());
    }
    Ok(out)
}
