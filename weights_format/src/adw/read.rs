use std::ops::Range;

use crate::crc32c::crc32c;
use crate::cursor::Cursor;
use crate::tensor::{check_finite, NonFinite, ShapeMismatch, TensorView};
use crate::DType;

use super::{
    align_up, dtype_from_code, meta_type, tag, AdwError, Anchor, MetaRef, WeightFile, CRC_LEN,
    FORMAT_VERSION, MAGIC, PREAMBLE_LEN,
};

/// The smallest tensor table entry (empty name, rank 0): name length (4), dtype (1), rank (1),
/// offset (8), length (8), CRC (4). Counts are checked against it before anything is reserved.
const MIN_TENSOR_ENTRY: usize = 26;
/// Key length (4), type (1), and the smallest value (a 4-byte length of an empty string).
const MIN_META_ENTRY: usize = 9;
const ANCHOR_LEN: usize = 24;

#[derive(Debug)]
struct Entry<'a> {
    name: &'a str,
    dtype: DType,
    dims: Range<usize>,
    offset: usize,
    len: usize,
    crc: u32,
}

impl Entry<'_> {
    fn end(&self) -> usize {
        self.offset + self.len
    }
}

/// The checked header of an `.adw` file: everything but the tensor data, which it describes.
///
/// [`AdwHeader::parse`] needs only the file's first bytes (up to the header length recorded in
/// its preamble) and the file's size, so that a reader can check a file's header, and what it
/// declares, before reading (and allocating for) its body: see [`crate::AdwFile`]. It checks
/// the header checksum, the version, the file length, every section, and every tensor's
/// shape, range and place in the layout against the file's size; [`AdwReader::parse`] adds
/// the padding and the data checksums.
#[derive(Debug)]
pub struct AdwHeader<'a> {
    version: (u16, u16),
    header_len: usize,
    file_len: usize,
    config_text: &'a str,
    anchors: Vec<Anchor>,
    metadata: Vec<(&'a str, MetaRef<'a>)>,
    entries: Vec<Entry<'a>>,
    dims: Vec<usize>,
}

/// One entry of the tensor table: a tensor's name, type, shape and place in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TableEntry<'a> {
    /// The tensor's name.
    pub name: &'a str,
    /// Its element type.
    pub dtype: DType,
    /// Its shape, outermost dimension first.
    pub shape: &'a [usize],
    /// Offset of its data from the start of the file.
    pub offset: u64,
    /// Bytes of its data.
    pub byte_len: u64,
}

/// A checked, zero-copy view of an `.adw` file in memory.
///
/// [`AdwReader::parse`] checks everything before it returns: the header checksum, every
/// offset, length, count and shape against the input's size (before allocating anything in
/// proportion to them), the layout, and every tensor's data checksum. Allocation is bounded by
/// a small multiple of the header's size. Tensor data is then borrowed, not copied.
#[derive(Debug)]
pub struct AdwReader<'a> {
    header: AdwHeader<'a>,
    bytes: &'a [u8],
}

fn malformed(at: usize, what: impl Into<String>) -> AdwError {
    AdwError::Malformed {
        at,
        what: what.into(),
    }
}

fn magic_hint(bytes: &[u8]) -> &'static str {
    let n = bytes.len().min(8);
    if n >= 4 && bytes[..4] == MAGIC[..4] {
        return ": line endings were converted, copy the file in binary mode";
    }
    if bytes.len() >= 9 && bytes[8] == b'{' {
        return ": it looks like a safetensors file, read it with `anchordist import safetensors`";
    }
    if bytes.len() >= 16 {
        let word = |i: usize| i32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
        if (0..10).contains(&word(0)) && (0..10).contains(&word(4)) && (0..1000).contains(&word(8))
        {
            return ": it looks like a Darknet .weights file, read it with `anchordist import darknet`";
        }
    }
    ""
}

impl<'a> AdwHeader<'a> {
    /// Parses and checks the header of an `.adw` file of `file_len` bytes from `prefix`, its
    /// first bytes: at least the header length recorded in its preamble, or the whole file if
    /// that is shorter (more may be given, up to the whole file). Errors are those that
    /// [`AdwReader::parse`] gives for the whole file, but for the data's padding and checksums.
    pub fn parse(prefix: &'a [u8], file_len: u64) -> Result<Self, AdwError> {
        let len = usize::try_from(file_len).unwrap_or(usize::MAX);
        let bytes = &prefix[..prefix.len().min(len)];
        if len == 0 {
            return Err(AdwError::Empty);
        }
        let m = len.min(MAGIC.len()).min(bytes.len());
        if bytes[..m] != MAGIC[..m] {
            return Err(AdwError::NotAdw {
                found: bytes[..m]
                    .iter()
                    .map(|b| format!("{b:02x}"))
                    .collect::<Vec<_>>()
                    .join(" "),
                hint: magic_hint(bytes),
            });
        }
        // Bytes 0..16 and the trailing header CRC keep their meaning in every version, so a
        // corrupt file is told apart from a newer one before the version is looked at.
        let mut c = Cursor::new(bytes, MAGIC.len(), len);
        let (Some(major), Some(minor), Some(header_len)) = (
            c.array().map(u16::from_le_bytes),
            c.array().map(u16::from_le_bytes),
            c.u32(),
        ) else {
            return Err(AdwError::TooShort { len });
        };
        let header_len = header_len as usize;
        if header_len < 16 + CRC_LEN || header_len > len {
            return Err(AdwError::HeaderLength {
                header_len: header_len as u64,
                len,
            });
        }
        if bytes.len() < header_len {
            // The caller's prefix stops inside the header it says the file has.
            return Err(AdwError::Truncated {
                recorded: header_len as u64,
                len: bytes.len(),
            });
        }
        let crc_at = header_len - CRC_LEN;
        let stored = u32::from_le_bytes(bytes[crc_at..header_len].try_into().expect("4 bytes"));
        let computed = crc32c(&bytes[..crc_at]);
        if stored != computed {
            return Err(AdwError::HeaderChecksum { stored, computed });
        }
        match major {
            0 => return Err(AdwError::PreRelease { minor }),
            m if m > FORMAT_VERSION.0 => return Err(AdwError::FutureVersion { major, minor }),
            _ => {}
        }
        if header_len < PREAMBLE_LEN + CRC_LEN {
            return Err(malformed(
                12,
                format!("header length {header_len} is below the minimum 28"),
            ));
        }
        let recorded = Cursor::new(bytes, 16, 24).u64().expect("header_len >= 28");
        // Checked before the sections so that a cut-off file is reported as truncated, not by
        // the first tensor whose data happens to be missing.
        if recorded > len as u64 {
            return Err(AdwError::Truncated { recorded, len });
        }
        if recorded < len as u64 {
            return Err(AdwError::TrailingBytes { recorded, len });
        }

        let mut r = AdwHeader {
            version: (major, minor),
            header_len,
            file_len: len,
            config_text: "",
            anchors: Vec::new(),
            metadata: Vec::new(),
            entries: Vec::new(),
            dims: Vec::new(),
        };
        let mut seen = [false; 4];
        let mut s = Cursor::new(bytes, PREAMBLE_LEN, crc_at);
        while s.remaining() > 0 {
            let at = s.pos();
            let (Some(t), Some(body_len)) = (s.u32(), s.u32()) else {
                return Err(malformed(
                    at,
                    "section header cut off by the end of the header",
                ));
            };
            let body_at = s.pos();
            let Some(body_bytes) = s.take(body_len as usize) else {
                return Err(malformed(
                    at,
                    format!("section {t} of {body_len} bytes runs past the end of the header"),
                ));
            };
            if !(tag::CONFIG..=tag::TENSORS).contains(&t) {
                // A section added by a later minor version: skipping it is the versioning rule.
                continue;
            }
            let slot = &mut seen[(t - 1) as usize];
            if *slot {
                return Err(malformed(at, format!("section {t} appears twice")));
            }
            *slot = true;
            let body = Cursor::new(bytes, body_at, body_at + body_bytes.len());
            match t {
                tag::CONFIG => r.config_text = utf8(body_bytes, body_at, "the configuration text")?,
                tag::ANCHORS => r.parse_anchors(body)?,
                tag::METADATA => r.parse_metadata(body)?,
                _ => r.parse_tensors(body)?,
            }
        }
        for (i, name) in ["configuration", "anchors", "metadata", "tensors"]
            .iter()
            .enumerate()
        {
            if !seen[i] {
                return Err(malformed(
                    PREAMBLE_LEN,
                    format!("the {name} section (tag {}) is missing", i + 1),
                ));
            }
        }
        r.check_layout(None)?;
        Ok(r)
    }

    fn parse_anchors(&mut self, mut c: Cursor<'a>) -> Result<(), AdwError> {
        let at = c.pos();
        let count = c
            .u32()
            .ok_or_else(|| malformed(at, "anchors section shorter than its count"))?
            as usize;
        if count.checked_mul(ANCHOR_LEN) != Some(c.remaining()) {
            return Err(malformed(
                at,
                format!(
                    "{count} anchors need {} bytes but the section holds {}",
                    count as u128 * 24,
                    c.remaining()
                ),
            ));
        }
        self.anchors = (0..count)
            .map(|_| {
                let mut f = || f64::from_bits(c.u64().expect("length checked above"));
                Anchor {
                    distance: f(),
                    prior_width: f(),
                    prior_height: f(),
                }
            })
            .collect();
        Ok(())
    }

    fn parse_metadata(&mut self, mut c: Cursor<'a>) -> Result<(), AdwError> {
        let at = c.pos();
        let count = c
            .u32()
            .ok_or_else(|| malformed(at, "metadata section shorter than its count"))?
            as usize;
        bounded_count(count, MIN_META_ENTRY, &c, at, "metadata entries")?;
        self.metadata.reserve_exact(count);
        for i in 0..count {
            let key = string(&mut c, &format!("metadata entry {i}'s key"))?;
            let ty_at = c.pos();
            let ty = c
                .u8()
                .ok_or_else(|| malformed(ty_at, format!("metadata `{key}` has no type")))?;
            let cut = || malformed(ty_at, format!("metadata `{key}`'s value is cut off"));
            let value = match ty {
                meta_type::U64 => MetaRef::U64(c.u64().ok_or_else(cut)?),
                meta_type::I64 => MetaRef::I64(c.u64().ok_or_else(cut)? as i64),
                meta_type::F64 => MetaRef::F64(f64::from_bits(c.u64().ok_or_else(cut)?)),
                meta_type::STR => {
                    MetaRef::Str(string(&mut c, &format!("metadata `{key}`'s value"))?)
                }
                meta_type::BYTES => MetaRef::Bytes(counted(&mut c).ok_or_else(cut)?),
                _ => {
                    return Err(self.unknown(ty_at, format!("metadata `{key}` has type code {ty}")))
                }
            };
            self.metadata.push((key, value));
        }
        if c.remaining() != 0 {
            return Err(malformed(
                c.pos(),
                format!(
                    "{} bytes left over after the metadata entries",
                    c.remaining()
                ),
            ));
        }
        let mut order: Vec<usize> = (0..self.metadata.len()).collect();
        order.sort_unstable_by_key(|&i| self.metadata[i].0);
        if let Some(w) = order
            .windows(2)
            .find(|w| self.metadata[w[0]].0 == self.metadata[w[1]].0)
        {
            return Err(AdwError::DuplicateKey {
                key: self.metadata[w[0]].0.to_string(),
            });
        }
        Ok(())
    }

    fn parse_tensors(&mut self, mut c: Cursor<'a>) -> Result<(), AdwError> {
        let at = c.pos();
        let count = c
            .u32()
            .ok_or_else(|| malformed(at, "tensor section shorter than its count"))?
            as usize;
        bounded_count(count, MIN_TENSOR_ENTRY, &c, at, "tensor table entries")?;
        self.entries.reserve_exact(count);
        for i in 0..count {
            let name = string(&mut c, &format!("tensor {i}'s name"))?;
            let at = c.pos();
            let cut = || malformed(at, format!("tensor `{name}`'s table entry is cut off"));
            let code = c.u8().ok_or_else(cut)?;
            let dtype = dtype_from_code(code).ok_or_else(|| {
                self.unknown(at, format!("tensor `{name}` has dtype code {code}"))
            })?;
            let rank = c.u8().ok_or_else(cut)? as usize;
            let shape_bytes = c.take(rank * 8).ok_or_else(cut)?;
            let (Some(offset), Some(length), Some(crc)) = (c.u64(), c.u64(), c.u32()) else {
                return Err(cut());
            };
            let shape: Vec<u64> = shape_bytes
                .chunks_exact(8)
                .map(|d| u64::from_le_bytes(d.try_into().expect("8 bytes")))
                .collect();
            let dims = ShapeMismatch::check(name, &shape, dtype, length)
                .map_err(AdwError::ShapeMismatch)?;
            let end = offset.saturating_add(length);
            if end > self.file_len as u64 {
                return Err(AdwError::TensorPastEnd {
                    name: name.to_string(),
                    begin: offset,
                    end,
                    len: self.file_len,
                });
            }
            let start = self.dims.len();
            self.dims.extend(dims);
            self.entries.push(Entry {
                name,
                dtype,
                dims: start..self.dims.len(),
                offset: offset as usize,
                len: length as usize,
                crc,
            });
        }
        if c.remaining() != 0 {
            return Err(malformed(
                c.pos(),
                format!("{} bytes left over after the tensor table", c.remaining()),
            ));
        }
        let mut order: Vec<usize> = (0..self.entries.len()).collect();
        order.sort_unstable_by_key(|&i| self.entries[i].name);
        if let Some(w) = order
            .windows(2)
            .find(|w| self.entries[w[0]].name == self.entries[w[1]].name)
        {
            return Err(AdwError::DuplicateTensor {
                name: self.entries[w[0]].name.to_string(),
            });
        }
        Ok(())
    }

    /// Each tensor, in order of offset (empty ones first on a tie), starts at the first
    /// multiple of 64 at or after the end of the data before it; the file ends with the last.
    /// With the file's bytes, the padding between tensors must be zero too.
    fn check_layout(&self, file: Option<&[u8]>) -> Result<(), AdwError> {
        let mut order: Vec<usize> = (0..self.entries.len()).collect();
        order.sort_by_key(|&i| (self.entries[i].offset, self.entries[i].len));
        let mut prev_end = self.header_len;
        let mut prev: Option<&str> = None;
        for &i in &order {
            let e = &self.entries[i];
            let (begin, end) = (e.offset, e.end());
            if begin % super::ALIGNMENT != 0 {
                return Err(AdwError::Misaligned {
                    name: e.name.to_string(),
                    offset: begin as u64,
                });
            }
            if begin < prev_end {
                return Err(AdwError::Overlap {
                    name: e.name.to_string(),
                    begin: begin as u64,
                    end: end as u64,
                    other: prev.map_or("the header".to_string(), |p| format!("tensor `{p}`")),
                    other_end: prev_end as u64,
                });
            }
            let expected = align_up(prev_end);
            if begin != expected {
                return Err(AdwError::Gap {
                    name: e.name.to_string(),
                    offset: begin as u64,
                    expected: expected as u64,
                });
            }
            if let Some(file) = file {
                if let Some(at) = (prev_end..begin).find(|&j| file[j] != 0) {
                    return Err(AdwError::NonzeroPadding {
                        at,
                        value: file[at],
                    });
                }
            }
            prev_end = end;
            prev = Some(e.name);
        }
        if prev_end != self.file_len {
            // Bytes after the last tensor would be covered by no checksum.
            return Err(malformed(16, format!(
                "the header records a file length of {} bytes, but the data ends at byte {prev_end}",
                self.file_len
            )));
        }
        Ok(())
    }

    fn unknown(&self, at: usize, what: String) -> AdwError {
        if self.version.1 > FORMAT_VERSION.1 {
            AdwError::NewerFeature {
                what,
                major: self.version.0,
                minor: self.version.1,
            }
        } else {
            malformed(
                at,
                format!(
                    "{what}, which format {}.{} does not define",
                    self.version.0, self.version.1
                ),
            )
        }
    }

    /// The file's format version, `(major, minor)`.
    pub fn version(&self) -> (u16, u16) {
        self.version
    }

    /// The file's size in bytes, as recorded in its preamble (and checked).
    pub fn file_len(&self) -> u64 {
        self.file_len as u64
    }

    /// The header's size in bytes: where the tensor data may start.
    pub fn header_len(&self) -> u64 {
        self.header_len as u64
    }

    /// The model configuration text.
    pub fn config_text(&self) -> &'a str {
        self.config_text
    }

    /// The anchors, in predictor order.
    pub fn anchors(&self) -> &[Anchor] {
        &self.anchors
    }

    /// The metadata entries, in file order.
    pub fn metadata(&self) -> impl Iterator<Item = (&'a str, MetaRef<'a>)> + '_ {
        self.metadata.iter().copied()
    }

    /// The metadata value with this key.
    pub fn meta(&self, key: &str) -> Option<MetaRef<'a>> {
        self.metadata
            .iter()
            .find(|(k, _)| *k == key)
            .map(|&(_, v)| v)
    }

    /// The tensor table, in table order.
    pub fn table(&self) -> impl Iterator<Item = TableEntry<'_>> + '_ {
        self.entries.iter().map(|e| TableEntry {
            name: e.name,
            dtype: e.dtype,
            shape: &self.dims[e.dims.clone()],
            offset: e.offset as u64,
            byte_len: e.len as u64,
        })
    }
}

impl<'a> AdwReader<'a> {
    /// Parses and checks an `.adw` file held in memory.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, AdwError> {
        let header = AdwHeader::parse(bytes, bytes.len() as u64)?;
        header.check_layout(Some(bytes))?;
        for e in &header.entries {
            let computed = crc32c(&bytes[e.offset..e.end()]);
            if e.crc != computed {
                return Err(AdwError::DataChecksum {
                    name: e.name.to_string(),
                    stored: e.crc,
                    computed,
                });
            }
        }
        Ok(AdwReader { header, bytes })
    }

    /// The checked header: configuration, anchors, metadata and the tensor table.
    pub fn header(&self) -> &AdwHeader<'a> {
        &self.header
    }

    /// The file's format version, `(major, minor)`.
    pub fn version(&self) -> (u16, u16) {
        self.header.version
    }

    /// The model configuration text.
    pub fn config_text(&self) -> &'a str {
        self.header.config_text
    }

    /// The anchors, in predictor order.
    pub fn anchors(&self) -> &[Anchor] {
        &self.header.anchors
    }

    /// The metadata entries, in file order.
    pub fn metadata(&self) -> impl Iterator<Item = (&'a str, MetaRef<'a>)> + '_ {
        self.header.metadata()
    }

    /// The metadata value with this key.
    pub fn meta(&self, key: &str) -> Option<MetaRef<'a>> {
        self.header.meta(key)
    }

    /// The tensors, in table order.
    pub fn tensors(&self) -> impl Iterator<Item = TensorView<'_>> + '_ {
        self.header.entries.iter().map(|e| self.view(e))
    }

    /// The tensor with this name.
    pub fn tensor(&self, name: &str) -> Option<TensorView<'_>> {
        self.header
            .entries
            .iter()
            .find(|e| e.name == name)
            .map(|e| self.view(e))
    }

    /// The first NaN or infinity in any float tensor; see [`check_finite`].
    pub fn check_finite(&self) -> Result<(), NonFinite> {
        check_finite(self.tensors())
    }

    /// An owned copy of the whole file.
    pub fn to_weight_file(&self) -> WeightFile {
        WeightFile {
            config_text: self.config_text().to_string(),
            anchors: self.anchors().to_vec(),
            metadata: self
                .metadata()
                .map(|(k, v)| (k.to_string(), v.to_value()))
                .collect(),
            tensors: self.tensors().map(|t| t.to_tensor()).collect(),
        }
    }

    fn view(&self, e: &Entry<'a>) -> TensorView<'_> {
        let dims = &self.header.dims[e.dims.clone()];
        TensorView::checked(e.name, e.dtype, dims, &self.bytes[e.offset..e.end()])
    }
}

fn bounded_count(
    count: usize,
    min_entry: usize,
    c: &Cursor<'_>,
    at: usize,
    what: &str,
) -> Result<(), AdwError> {
    if count.saturating_mul(min_entry) > c.remaining() {
        return Err(malformed(
            at,
            format!("{count} {what} cannot fit in the {} bytes that follow (each takes at least {min_entry})", c.remaining()),
        ));
    }
    Ok(())
}

fn counted<'a>(c: &mut Cursor<'a>) -> Option<&'a [u8]> {
    let n = c.u32()?;
    c.take(n as usize)
}

fn string<'a>(c: &mut Cursor<'a>, what: &str) -> Result<&'a str, AdwError> {
    let at = c.pos();
    let bytes = counted(c)
        .ok_or_else(|| malformed(at, format!("{what} runs past the end of its section")))?;
    utf8(bytes, at + 4, what)
}

fn utf8<'a>(bytes: &'a [u8], at: usize, what: &str) -> Result<&'a str, AdwError> {
    std::str::from_utf8(bytes)
        .map_err(|e| malformed(at + e.valid_up_to(), format!("{what} is not valid UTF-8")))
}
