use std::io::{self, Write};
use std::path::Path;

use crate::crc32c::crc32c;

use super::{
    align_up, dtype_code, meta_type, tag, AdwError, MetaValue, WeightFile, ALIGNMENT, CRC_LEN,
    FORMAT_VERSION, MAGIC, PREAMBLE_LEN,
};

/// A laid-out header and where each tensor's data goes.
struct Layout {
    header: Vec<u8>,
    offsets: Vec<usize>,
}

fn field_len(
    what: impl FnOnce() -> String,
    len: usize,
    field: &'static str,
) -> Result<u32, AdwError> {
    u32::try_from(len).map_err(|_| AdwError::TooLarge {
        what: what(),
        len: len as u64,
        limit: u64::from(u32::MAX),
        field,
    })
}

fn put_counted(
    h: &mut Vec<u8>,
    bytes: &[u8],
    what: impl FnOnce() -> String,
) -> Result<(), AdwError> {
    h.extend_from_slice(&field_len(what, bytes.len(), "length field")?.to_le_bytes());
    h.extend_from_slice(bytes);
    Ok(())
}

/// Appends a section whose body `fill` writes, back-patching its length.
fn section(
    h: &mut Vec<u8>,
    t: u32,
    fill: impl FnOnce(&mut Vec<u8>) -> Result<(), AdwError>,
) -> Result<(), AdwError> {
    h.extend_from_slice(&t.to_le_bytes());
    let len_at = h.len();
    h.extend_from_slice(&[0; 4]);
    fill(h)?;
    let body_len = field_len(|| format!("section {t}"), h.len() - len_at - 4, "section")?;
    h[len_at..len_at + 4].copy_from_slice(&body_len.to_le_bytes());
    Ok(())
}

impl WeightFile {
    fn layout(&self) -> Result<Layout, AdwError> {
        let mut names: Vec<&str> = self.tensors.iter().map(|t| t.name()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(AdwError::DuplicateTensor {
                name: w[0].to_string(),
            });
        }
        let count =
            |n: usize, what: &str| field_len(|| format!("the number of {what} ({n})"), n, "count");

        let mut h = Vec::with_capacity(
            PREAMBLE_LEN + self.config_text.len() + 64 * self.tensors.len() + 256,
        );
        h.extend_from_slice(&MAGIC);
        h.extend_from_slice(&FORMAT_VERSION.0.to_le_bytes());
        h.extend_from_slice(&FORMAT_VERSION.1.to_le_bytes());
        h.extend_from_slice(&[0; 12]); // header length and file length, patched below
        section(&mut h, tag::CONFIG, |h| {
            h.extend_from_slice(self.config_text.as_bytes());
            Ok(())
        })?;
        section(&mut h, tag::ANCHORS, |h| {
            h.extend_from_slice(&count(self.anchors.len(), "anchors")?.to_le_bytes());
            for a in &self.anchors {
                for v in [a.distance, a.prior_width, a.prior_height] {
                    h.extend_from_slice(&v.to_bits().to_le_bytes());
                }
            }
            Ok(())
        })?;
        section(&mut h, tag::METADATA, |h| {
            h.extend_from_slice(&count(self.metadata.len(), "metadata entries")?.to_le_bytes());
            for (key, value) in &self.metadata {
                put_counted(h, key.as_bytes(), || format!("metadata key `{key}`"))?;
                let (ty, fixed) = match value {
                    MetaValue::U64(v) => (meta_type::U64, v.to_le_bytes()),
                    MetaValue::I64(v) => (meta_type::I64, v.to_le_bytes()),
                    MetaValue::F64(v) => (meta_type::F64, v.to_bits().to_le_bytes()),
                    MetaValue::Str(s) => {
                        h.push(meta_type::STR);
                        put_counted(h, s.as_bytes(), || format!("metadata `{key}`'s text"))?;
                        continue;
                    }
                    MetaValue::Bytes(b) => {
                        h.push(meta_type::BYTES);
                        put_counted(h, b, || format!("metadata `{key}`'s bytes"))?;
                        continue;
                    }
                };
                h.push(ty);
                h.extend_from_slice(&fixed);
            }
            Ok(())
        })?;
        let mut entry_at = Vec::with_capacity(self.tensors.len());
        section(&mut h, tag::TENSORS, |h| {
            h.extend_from_slice(&count(self.tensors.len(), "tensors")?.to_le_bytes());
            for t in &self.tensors {
                put_counted(h, t.name().as_bytes(), || {
                    format!("tensor `{}`'s name", t.name())
                })?;
                h.push(dtype_code(t.dtype()));
                let rank = u8::try_from(t.shape().len()).map_err(|_| AdwError::TooLarge {
                    what: format!("tensor `{}`'s rank", t.name()),
                    len: t.shape().len() as u64,
                    limit: 255,
                    field: "rank",
                })?;
                h.push(rank);
                for &d in t.shape() {
                    h.extend_from_slice(&(d as u64).to_le_bytes());
                }
                entry_at.push(h.len());
                h.extend_from_slice(&[0; 16]); // offset and length, patched below
                h.extend_from_slice(&crc32c(t.data()).to_le_bytes());
            }
            Ok(())
        })?;
        let header_len = h.len() + CRC_LEN;
        let header_len_u32 = field_len(|| "the header".to_string(), header_len, "header")?;

        let mut offsets = Vec::with_capacity(self.tensors.len());
        let mut end = header_len;
        for (t, &at) in self.tensors.iter().zip(&entry_at) {
            let offset = align_up(end);
            end = offset + t.data().len();
            h[at..at + 8].copy_from_slice(&(offset as u64).to_le_bytes());
            h[at + 8..at + 16].copy_from_slice(&(t.data().len() as u64).to_le_bytes());
            offsets.push(offset);
        }
        h[12..16].copy_from_slice(&header_len_u32.to_le_bytes());
        h[16..24].copy_from_slice(&(end as u64).to_le_bytes());
        let crc = crc32c(&h);
        h.extend_from_slice(&crc.to_le_bytes());
        Ok(Layout { header: h, offsets })
    }

    fn write_layout(&self, layout: &Layout, w: &mut dyn Write) -> io::Result<()> {
        const ZEROS: [u8; ALIGNMENT] = [0; ALIGNMENT];
        w.write_all(&layout.header)?;
        let mut pos = layout.header.len();
        for (t, &offset) in self.tensors.iter().zip(&layout.offsets) {
            w.write_all(&ZEROS[..offset - pos])?;
            w.write_all(t.data())?;
            pos = offset + t.data().len();
        }
        w.flush()
    }

    /// Writes the file to `w`. Nothing is written if the file is invalid (duplicate tensor
    /// names, a field too large for the format).
    pub fn write_to(&self, w: &mut dyn Write) -> Result<(), AdwError> {
        let layout = self.layout()?;
        self.write_layout(&layout, w).map_err(AdwError::Write)
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, AdwError> {
        let layout = self.layout()?;
        let data: usize = self
            .tensors
            .iter()
            .map(|t| t.data().len() + ALIGNMENT)
            .sum();
        let mut out = Vec::with_capacity(layout.header.len() + data);
        self.write_layout(&layout, &mut out)
            .expect("writing to a Vec cannot fail");
        Ok(out)
    }

    /// Writes the file to `path` atomically (see [`crate::write_atomic`]): on any error the
    /// file that was at `path` before is left as it was.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), AdwError> {
        let path = path.as_ref();
        let layout = self.layout()?;
        crate::write_atomic(path, |w| self.write_layout(&layout, w)).map_err(|source| {
            AdwError::Io {
                path: path.to_path_buf(),
                error: source,
            }
        })
    }
}
