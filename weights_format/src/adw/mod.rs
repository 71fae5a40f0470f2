//! The `.adw` container: model configuration, anchors, typed metadata and tensors in one
//! checksummed file. The byte layout is specified in `weights_format/FORMAT.md`; the constants
//! here are its tables.

mod error;
mod read;
mod write;

pub use error::AdwError;
pub use read::{AdwHeader, AdwReader, TableEntry};

use std::collections::BTreeMap;
use std::path::Path;

use crate::tensor::Tensor;
use crate::DType;

/// The first eight bytes of every `.adw` file. The high first byte catches 7-bit transfers;
/// CR LF, 0x1A and LF catch line-ending conversion (the same design as PNG's signature).
pub const MAGIC: [u8; 8] = [0x89, b'A', b'D', b'W', b'\r', b'\n', 0x1a, b'\n'];

/// The format version this build writes, and the newest it reads: `(major, minor)`.
pub const FORMAT_VERSION: (u16, u16) = (1, 0);

/// Tensor data starts at multiples of this many bytes from the start of the file.
pub const ALIGNMENT: usize = 64;

/// Bytes 0..24: magic, major, minor, header length, file length.
const PREAMBLE_LEN: usize = 24;
/// The header ends with a CRC-32C of everything before it.
const CRC_LEN: usize = 4;

mod tag {
    pub const CONFIG: u32 = 1;
    pub const ANCHORS: u32 = 2;
    pub const METADATA: u32 = 3;
    pub const TENSORS: u32 = 4;
}

mod meta_type {
    pub const U64: u8 = 1;
    pub const I64: u8 = 2;
    pub const F64: u8 = 3;
    pub const STR: u8 = 4;
    pub const BYTES: u8 = 5;
}

const fn dtype_code(d: DType) -> u8 {
    match d {
        DType::F32 => 1,
        DType::F16 => 2,
        DType::BF16 => 3,
        DType::U8 => 4,
        DType::U64 => 5,
        DType::I64 => 6,
    }
}

fn dtype_from_code(code: u8) -> Option<DType> {
    DType::ALL.into_iter().find(|&d| dtype_code(d) == code)
}

const fn align_up(n: usize) -> usize {
    n.div_ceil(ALIGNMENT) * ALIGNMENT
}

/// One predictor's priors: its anchor distance and its prior box.
///
/// Equality compares bit patterns, so that a stored value (even a NaN) equals itself after a
/// round trip.
#[derive(Clone, Copy, Debug)]
pub struct Anchor {
    /// Anchor distance in metres.
    pub distance: f64,
    /// Prior box width, as a fraction of the image width.
    pub prior_width: f64,
    /// Prior box height, as a fraction of the image height.
    pub prior_height: f64,
}

impl PartialEq for Anchor {
    fn eq(&self, o: &Self) -> bool {
        self.distance.to_bits() == o.distance.to_bits()
            && self.prior_width.to_bits() == o.prior_width.to_bits()
            && self.prior_height.to_bits() == o.prior_height.to_bits()
    }
}

/// A typed metadata value (for checkpoints: the step, the RNG state, hyper-parameters).
///
/// Equality compares `F64` by bit pattern, as [`Anchor`] does.
#[derive(Clone, Debug)]
pub enum MetaValue {
    /// An unsigned integer, e.g. `train.step`.
    U64(u64),
    /// A signed integer.
    I64(i64),
    /// A double, e.g. `train.learning_rate`.
    F64(f64),
    /// UTF-8 text.
    Str(String),
    /// Opaque bytes, e.g. `train.rng_state`.
    Bytes(Vec<u8>),
}

impl PartialEq for MetaValue {
    fn eq(&self, o: &Self) -> bool {
        self.as_ref() == o.as_ref()
    }
}

impl MetaValue {
    /// A borrowed view, the form in which [`AdwReader`] hands out values.
    pub fn as_ref(&self) -> MetaRef<'_> {
        match self {
            MetaValue::U64(v) => MetaRef::U64(*v),
            MetaValue::I64(v) => MetaRef::I64(*v),
            MetaValue::F64(v) => MetaRef::F64(*v),
            MetaValue::Str(s) => MetaRef::Str(s),
            MetaValue::Bytes(b) => MetaRef::Bytes(b),
        }
    }
}

/// A metadata value borrowed from a file's bytes; see [`MetaValue`].
///
/// Equality compares `F64` by bit pattern, as [`Anchor`] does.
#[derive(Clone, Copy, Debug)]
pub enum MetaRef<'a> {
    /// An unsigned integer.
    U64(u64),
    /// A signed integer.
    I64(i64),
    /// A double.
    F64(f64),
    /// UTF-8 text.
    Str(&'a str),
    /// Opaque bytes.
    Bytes(&'a [u8]),
}

impl PartialEq for MetaRef<'_> {
    fn eq(&self, o: &Self) -> bool {
        match (*self, *o) {
            (MetaRef::U64(a), MetaRef::U64(b)) => a == b,
            (MetaRef::I64(a), MetaRef::I64(b)) => a == b,
            (MetaRef::F64(a), MetaRef::F64(b)) => a.to_bits() == b.to_bits(),
            (MetaRef::Str(a), MetaRef::Str(b)) => a == b,
            (MetaRef::Bytes(a), MetaRef::Bytes(b)) => a == b,
            _ => false,
        }
    }
}

impl MetaRef<'_> {
    /// An owned copy.
    pub fn to_value(&self) -> MetaValue {
        match *self {
            MetaRef::U64(v) => MetaValue::U64(v),
            MetaRef::I64(v) => MetaValue::I64(v),
            MetaRef::F64(v) => MetaValue::F64(v),
            MetaRef::Str(s) => MetaValue::Str(s.to_string()),
            MetaRef::Bytes(b) => MetaValue::Bytes(b.to_vec()),
        }
    }
}

/// A whole `.adw` file in memory: what a model or a training checkpoint consists of.
///
/// ```
/// use anchordist_weights::{Anchor, DType, MetaValue, Tensor, WeightFile};
///
/// let mut file = WeightFile::new("[net]\nwidth=416\nheight=128\n");
/// file.anchors.push(Anchor { distance: 12.5, prior_width: 0.08, prior_height: 0.2 });
/// file.metadata.insert("train.step".into(), MetaValue::U64(1200));
/// file.tensors.push(Tensor::from_f32("head.conv.bias", vec![2], &[0.25, -1.0]).unwrap());
/// file.tensors.push(Tensor::from_f32_as("head.conv.weight", vec![2, 1, 1, 1], &[1.0, 2.0], DType::F16).unwrap());
///
/// let bytes = file.to_bytes().unwrap();
/// assert_eq!(WeightFile::from_bytes(&bytes).unwrap(), file);
///
/// // Zero-copy reading, e.g. of bytes baked in with `include_bytes!`:
/// let reader = anchordist_weights::AdwReader::parse(&bytes).unwrap();
/// let bias = reader.tensor("head.conv.bias").unwrap().to_f32().unwrap();
/// assert_eq!(&*bias, &[0.25, -1.0]);
/// ```
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WeightFile {
    /// The model configuration, a Darknet-style `.cfg` text.
    pub config_text: String,
    /// One entry per predictor, in predictor order; empty for files without a detection head.
    pub anchors: Vec<Anchor>,
    /// Named typed values; see FORMAT.md for the names a training checkpoint uses.
    pub metadata: BTreeMap<String, MetaValue>,
    /// The tensors, in the order they are written; names must be unique.
    pub tensors: Vec<Tensor>,
}

impl WeightFile {
    /// An empty file with this configuration text.
    pub fn new(config_text: impl Into<String>) -> Self {
        WeightFile {
            config_text: config_text.into(),
            ..WeightFile::default()
        }
    }

    /// The tensor with this name.
    pub fn tensor(&self, name: &str) -> Option<&Tensor> {
        self.tensors.iter().find(|t| t.name() == name)
    }

    /// Parses and checks a whole file (see [`AdwReader::parse`]) and copies it out.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, AdwError> {
        Ok(AdwReader::parse(bytes)?.to_weight_file())
    }

    /// Reads and checks the file at `path`, its header before its body (see
    /// [`crate::AdwFile`]); errors name the path.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, AdwError> {
        let path = path.as_ref();
        let bytes = crate::AdwFile::open(path)?.read_all()?;
        Self::from_bytes(bytes.as_bytes()).map_err(|e| e.in_file(path))
    }
}
