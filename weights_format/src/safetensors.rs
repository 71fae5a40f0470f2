//! safetensors files (the format of Hugging Face's `safetensors` library), read and written
//! without that library.
//!
//! Layout: `N`, a u64 little-endian; then `N` bytes of UTF-8 JSON, an object mapping each
//! tensor name to `{"dtype": "F32", "shape": [..], "data_offsets": [begin, end]}` plus an
//! optional `"__metadata__": {string: string}`, possibly padded with trailing spaces; then the
//! data, with offsets relative to its start. The reader checks that the header is at most
//! 100 MB and inside the file, that the JSON is an object with exactly those fields and no
//! duplicate keys, that each dtype is one we read, that `product(shape) * dtype size` equals
//! `end - begin`, and that the tensors cover the data exactly: no gap, no overlap, nothing after.
//!
//! Names follow PyTorch's `state_dict` convention, e.g. `backbone.0.conv.weight`,
//! `backbone.0.bn.weight` (scale), `backbone.0.bn.bias`, `backbone.0.bn.running_mean`,
//! `backbone.0.bn.running_var`; the engine documents the mapping of its layers to them.

use std::collections::BTreeMap;
use std::fmt;
use std::io;
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::de::{self, Deserializer, MapAccess, Visitor};
use serde::Deserialize;

use crate::tensor::TensorView;
use crate::{DType, ShapeMismatch};

/// The largest header accepted, as in the reference implementation.
pub const MAX_HEADER_LEN: u64 = 100_000_000;

/// Dtypes that safetensors defines but that this crate does not read.
const OTHER_DTYPES: [&str; 16] = [
    "BOOL",
    "I8",
    "U16",
    "I16",
    "U32",
    "I32",
    "F64",
    "F8_E5M2",
    "F8_E4M3",
    "F8_E8M0",
    "F6_E2M3",
    "F6_E3M2",
    "F4",
    "C64",
    "F8_E4M3FNUZ",
    "F8_E5M2FNUZ",
];

/// Why a safetensors file could not be read or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SafetensorsError {
    /// The operating system refused to read or write `path`.
    #[error("cannot access `{}`: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: io::Error,
    },
    /// Fewer than 8 bytes.
    #[error("the file is {len} bytes, too short for a safetensors header length (8 bytes)")]
    TooShort {
        /// The input's length.
        len: usize,
    },
    /// The header length is above [`MAX_HEADER_LEN`].
    #[error("the header length field says {len} bytes, more than the 100 MB limit: this is not a safetensors file or it is corrupt")]
    HeaderTooLarge {
        /// The header length field.
        len: u64,
    },
    /// The header runs past the end of the input.
    #[error("the header length field says {header_len} bytes but only {available} follow it: the file is truncated")]
    HeaderPastEnd {
        /// The header length field.
        header_len: u64,
        /// Bytes after the length field.
        available: usize,
    },
    /// The header is not a JSON object of the expected shape.
    #[error("the header is not valid safetensors JSON: {0}")]
    Json(serde_json::Error),
    /// The header does not start with `{`.
    #[error("the header starts with byte {0:#04x}, not `{{`: this is not a safetensors file")]
    NotAnObject(u8),
    /// Two tensors, or two metadata entries, share a name.
    #[error("the name `{0}` appears twice in the header: names must be unique")]
    DuplicateName(String),
    /// A dtype this crate does not read.
    #[error("tensor `{name}` has dtype {dtype}, which anchordist does not read (it reads F32, F16, BF16, U8, U64 and I64): convert the tensor before exporting it")]
    UnsupportedDType {
        /// Tensor name.
        name: String,
        /// The dtype string.
        dtype: String,
    },
    /// A dtype string that safetensors does not define.
    #[error("tensor `{name}` has dtype {dtype:?}, which is not a safetensors dtype")]
    UnknownDType {
        /// Tensor name.
        name: String,
        /// The dtype string.
        dtype: String,
    },
    /// `product(shape) * dtype size` differs from the length of the byte range
    /// (`end - begin`).
    #[error("{0}, but data_offsets give {found}", found = .0.found)]
    ShapeMismatch(ShapeMismatch),
    /// `begin > end`.
    #[error("tensor `{name}`: data_offsets [{begin}, {end}] end before they begin")]
    ReversedOffsets {
        /// Tensor name.
        name: String,
        /// First byte.
        begin: u64,
        /// One past the last byte.
        end: u64,
    },
    /// A tensor's data lies past the end of the input.
    #[error("tensor `{name}`: data range {begin}..{end} is past the end of the data ({len} bytes): the file is truncated")]
    PastEnd {
        /// Tensor name.
        name: String,
        /// First byte (relative to the data).
        begin: u64,
        /// One past the last byte.
        end: u64,
        /// Bytes of data in the input.
        len: usize,
    },
    /// Two tensors' data ranges overlap.
    #[error("tensors `{first}` and `{second}` overlap at data bytes {begin}..{end}")]
    Overlap {
        /// The earlier tensor.
        first: String,
        /// The later tensor.
        second: String,
        /// Start of the overlap.
        begin: u64,
        /// End of the overlap.
        end: u64,
    },
    /// A tensor to be written is named `__metadata__`, the key safetensors reserves.
    #[error("a tensor cannot be named `__metadata__` in safetensors: that key holds the metadata; rename the tensor")]
    ReservedName,
    /// The header to be written exceeds [`MAX_HEADER_LEN`], so no reader would accept it.
    #[error("the safetensors header would be {len} bytes, more than the 100 MB that readers accept: store fewer tensors or less metadata")]
    HeaderTooLargeToWrite {
        /// The header's length.
        len: usize,
    },
    /// Data bytes that no tensor covers.
    #[error(
        "data bytes {begin}..{end} belong to no tensor: the file is corrupt or was appended to"
    )]
    Uncovered {
        /// First uncovered byte.
        begin: u64,
        /// One past the last.
        end: u64,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInfo {
    dtype: String,
    shape: Vec<u64>,
    data_offsets: [u64; 2],
}

/// The header as written, in file order; duplicates are kept here and refused later.
struct RawHeader {
    metadata: Vec<(String, String)>,
    tensors: Vec<(String, RawInfo)>,
}

impl<'de> Deserialize<'de> for RawHeader {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = RawHeader;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an object mapping tensor names to their dtype, shape and data_offsets")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<RawHeader, A::Error> {
                let mut h = RawHeader {
                    metadata: Vec::new(),
                    tensors: Vec::new(),
                };
                let mut seen_metadata = false;
                while let Some(key) = map.next_key::<String>()? {
                    if key == "__metadata__" {
                        if seen_metadata {
                            return Err(de::Error::custom("`__metadata__` appears twice"));
                        }
                        seen_metadata = true;
                        h.metadata = map.next_value::<Pairs>()?.0;
                    } else {
                        h.tensors.push((key, map.next_value()?));
                    }
                }
                Ok(h)
            }
        }
        d.deserialize_map(V)
    }
}

/// A JSON object of strings, in order, duplicates kept (a `BTreeMap` would drop them).
struct Pairs(Vec<(String, String)>);

impl<'de> Deserialize<'de> for Pairs {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Pairs;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an object of string values")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Pairs, A::Error> {
                let mut v = Vec::new();
                while let Some(kv) = map.next_entry::<String, String>()? {
                    v.push(kv);
                }
                Ok(Pairs(v))
            }
        }
        d.deserialize_map(V)
    }
}

fn first_duplicate<'n>(names: impl Iterator<Item = &'n str>) -> Option<&'n str> {
    let mut sorted: Vec<&str> = names.collect();
    sorted.sort_unstable();
    sorted.windows(2).find(|w| w[0] == w[1]).map(|w| w[0])
}

fn dtype_of(name: &str, s: &str) -> Result<DType, SafetensorsError> {
    if let Some(d) = DType::ALL.into_iter().find(|d| d.name() == s) {
        return Ok(d);
    }
    let (name, dtype) = (name.to_string(), s.to_string());
    Err(if OTHER_DTYPES.contains(&s) {
        SafetensorsError::UnsupportedDType { name, dtype }
    } else {
        SafetensorsError::UnknownDType { name, dtype }
    })
}

#[derive(Debug)]
struct Entry<'a> {
    name: String,
    dtype: DType,
    dims: Range<usize>,
    bytes: &'a [u8],
}

/// A checked, zero-copy view of a safetensors file in memory; tensors in data order.
#[derive(Debug)]
pub struct SafetensorsReader<'a> {
    metadata: BTreeMap<String, String>,
    entries: Vec<Entry<'a>>,
    dims: Vec<usize>,
}

impl<'a> SafetensorsReader<'a> {
    /// Parses and checks a whole file.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, SafetensorsError> {
        let Some(len_bytes) = bytes.get(..8) else {
            return Err(SafetensorsError::TooShort { len: bytes.len() });
        };
        let header_len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes"));
        if header_len > MAX_HEADER_LEN {
            return Err(SafetensorsError::HeaderTooLarge { len: header_len });
        }
        let available = bytes.len() - 8;
        if header_len > available as u64 {
            return Err(SafetensorsError::HeaderPastEnd {
                header_len,
                available,
            });
        }
        let json = &bytes[8..8 + header_len as usize];
        let data = &bytes[8 + json.len()..];
        if let Some(&b) = json.first().filter(|&&b| b != b'{') {
            return Err(SafetensorsError::NotAnObject(b));
        }
        let raw: RawHeader = serde_json::from_slice(json).map_err(SafetensorsError::Json)?;
        if let Some(d) = first_duplicate(raw.tensors.iter().map(|(n, _)| n.as_str()))
            .or_else(|| first_duplicate(raw.metadata.iter().map(|(k, _)| k.as_str())))
        {
            return Err(SafetensorsError::DuplicateName(d.to_string()));
        }

        let mut dims = Vec::new();
        let mut entries = Vec::with_capacity(raw.tensors.len());
        let mut ranges = Vec::with_capacity(raw.tensors.len());
        for (name, info) in raw.tensors {
            let dtype = dtype_of(&name, &info.dtype)?;
            let [begin, end] = info.data_offsets;
            if begin > end {
                return Err(SafetensorsError::ReversedOffsets { name, begin, end });
            }
            if end > data.len() as u64 {
                return Err(SafetensorsError::PastEnd {
                    name,
                    begin,
                    end,
                    len: data.len(),
                });
            }
            let shape_dims = ShapeMismatch::check(&name, &info.shape, dtype, end - begin)
                .map_err(SafetensorsError::ShapeMismatch)?;
            let start = dims.len();
            dims.extend(shape_dims);
            ranges.push((begin, end));
            entries.push(Entry {
                name,
                dtype,
                dims: start..dims.len(),
                bytes: &data[begin as usize..end as usize],
            });
        }
        let mut order: Vec<usize> = (0..entries.len()).collect();
        order.sort_by_key(|&i| ranges[i]);
        let mut covered = 0u64;
        let mut last: Option<usize> = None;
        for &i in &order {
            let (begin, end) = ranges[i];
            if begin < covered {
                let p = last.expect("covered > 0 only after a tensor");
                return Err(SafetensorsError::Overlap {
                    first: entries[p].name.clone(),
                    second: entries[i].name.clone(),
                    begin,
                    end: covered.min(end),
                });
            }
            if begin > covered {
                return Err(SafetensorsError::Uncovered {
                    begin: covered,
                    end: begin,
                });
            }
            covered = end;
            last = Some(i);
        }
        if covered != data.len() as u64 {
            return Err(SafetensorsError::Uncovered {
                begin: covered,
                end: data.len() as u64,
            });
        }
        let mut sorted: Vec<Option<Entry<'a>>> = entries.into_iter().map(Some).collect();
        let entries = order
            .iter()
            .map(|&i| sorted[i].take().expect("each index once"))
            .collect();
        Ok(SafetensorsReader {
            metadata: raw.metadata.into_iter().collect(),
            entries,
            dims,
        })
    }

    /// The `__metadata__` entries.
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// The tensors, in order of their data.
    pub fn tensors(&self) -> impl Iterator<Item = TensorView<'_>> + '_ {
        self.entries.iter().map(|e| self.view(e))
    }

    /// The tensor with this name.
    pub fn tensor(&self, name: &str) -> Option<TensorView<'_>> {
        self.entries
            .iter()
            .find(|e| e.name == name)
            .map(|e| self.view(e))
    }

    fn view<'s>(&'s self, e: &'s Entry<'a>) -> TensorView<'s> {
        TensorView::checked(&e.name, e.dtype, &self.dims[e.dims.clone()], e.bytes)
    }
}

/// A safetensors file holding `tensors` and `metadata`. Tensors are laid out by element size,
/// largest first, then by name (as the reference writer does), so that every tensor is aligned
/// to its element size when the file is loaded at an 8-byte boundary; the header is padded
/// with spaces to a multiple of 8 bytes.
///
/// ```
/// use std::collections::BTreeMap;
/// use anchordist_weights::{safetensors, Tensor};
/// let w = Tensor::from_f32("backbone.0.conv.weight", vec![1, 1, 1, 2], &[0.5, 2.0]).unwrap();
/// let bytes = safetensors::to_bytes(&[w.view()], &BTreeMap::new()).unwrap();
/// let file = safetensors::SafetensorsReader::parse(&bytes).unwrap();
/// assert_eq!(file.tensor("backbone.0.conv.weight").unwrap(), w.view());
/// ```
pub fn to_bytes(
    tensors: &[TensorView<'_>],
    metadata: &BTreeMap<String, String>,
) -> Result<Vec<u8>, SafetensorsError> {
    if let Some(d) = first_duplicate(tensors.iter().map(|t| t.name())) {
        return Err(SafetensorsError::DuplicateName(d.to_string()));
    }
    if tensors.iter().any(|t| t.name() == "__metadata__") {
        return Err(SafetensorsError::ReservedName);
    }
    let mut order: Vec<usize> = (0..tensors.len()).collect();
    order.sort_by_key(|&i| {
        (
            std::cmp::Reverse(tensors[i].dtype().size()),
            tensors[i].name(),
        )
    });
    // Written by hand rather than through a JSON map, which would sort the keys: the
    // reference writer lists `__metadata__` first, then the tensors in data order, each with
    // its fields in the order dtype, shape, data_offsets; matching it byte for byte lets a
    // file be compared with one written by PyTorch tooling.
    let quote = |s: &str| serde_json::to_string(s).expect("a string serialises");
    let mut json = String::from("{");
    if !metadata.is_empty() {
        json.push_str("\"__metadata__\":");
        json.push_str(&serde_json::to_string(metadata).expect("a map of strings serialises"));
    }
    let mut offset = 0u64;
    for &i in &order {
        let t = &tensors[i];
        let end = offset + t.bytes().len() as u64;
        if json.len() > 1 {
            json.push(',');
        }
        let shape: Vec<String> = t.shape().iter().map(|d| d.to_string()).collect();
        json.push_str(&format!(
            "{}:{{\"dtype\":\"{}\",\"shape\":[{}],\"data_offsets\":[{offset},{end}]}}",
            quote(t.name()),
            t.dtype().name(),
            shape.join(","),
        ));
        offset = end;
    }
    json.push('}');
    let mut json = json.into_bytes();
    json.resize(json.len().next_multiple_of(8), b' ');
    if json.len() as u64 > MAX_HEADER_LEN {
        return Err(SafetensorsError::HeaderTooLargeToWrite { len: json.len() });
    }
    let mut out = Vec::with_capacity(8 + json.len() + offset as usize);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    for &i in &order {
        out.extend_from_slice(tensors[i].bytes());
    }
    Ok(out)
}

/// Writes [`to_bytes`] to `path` atomically (see [`crate::write_atomic`]).
pub fn save(
    path: impl AsRef<Path>,
    tensors: &[TensorView<'_>],
    metadata: &BTreeMap<String, String>,
) -> Result<(), SafetensorsError> {
    let path = path.as_ref();
    let bytes = to_bytes(tensors, metadata)?;
    crate::write_atomic(path, |w| w.write_all(&bytes)).map_err(|source| SafetensorsError::Io {
        path: path.to_path_buf(),
        error: source,
    })
}
