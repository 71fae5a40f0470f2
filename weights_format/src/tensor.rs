//! Element types, owned tensors and borrowed tensor views, shared by all three file formats.

use std::borrow::Cow;
use std::fmt;

use crate::floats::{bf16_to_f32, f16_to_f32, f32_to_bf16, f32_to_f16};

/// The element type of a stored tensor. All are little-endian in every format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    /// IEEE 754 binary32.
    F32,
    /// IEEE 754 binary16.
    F16,
    /// bfloat16: the top 16 bits of a binary32.
    BF16,
    /// Unsigned bytes (e.g. an RNG state or a quantised table).
    U8,
    /// Unsigned 64-bit integers (e.g. per-parameter step counters).
    U64,
    /// Signed 64-bit integers, read as raw bytes: PyTorch stores batch normalisation's
    /// `num_batches_tracked` so, and a model exported from it must still be readable.
    I64,
}

impl DType {
    /// Every element type, in the order of their `.adw` codes.
    pub const ALL: [DType; 6] = [
        DType::F32,
        DType::F16,
        DType::BF16,
        DType::U8,
        DType::U64,
        DType::I64,
    ];

    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            DType::F32 => 4,
            DType::F16 | DType::BF16 => 2,
            DType::U8 => 1,
            DType::U64 | DType::I64 => 8,
        }
    }

    /// The name used in messages and in safetensors headers (`"F32"`, `"BF16"`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            DType::F32 => "F32",
            DType::F16 => "F16",
            DType::BF16 => "BF16",
            DType::U8 => "U8",
            DType::U64 => "U64",
            DType::I64 => "I64",
        }
    }

    /// Whether the elements are floating point (and so can be checked for NaN and infinity).
    pub const fn is_float(self) -> bool {
        matches!(self, DType::F32 | DType::F16 | DType::BF16)
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a tensor could not be built or converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TensorError {
    /// The data does not hold exactly `product(shape)` elements.
    #[error(
        "tensor `{name}`: shape {shape:?} of {dtype} holds {expected} bytes, but {found} bytes \
         were given"
    )]
    DataLength {
        /// Tensor name.
        name: String,
        /// The given shape.
        shape: Vec<usize>,
        /// The given element type.
        dtype: DType,
        /// `product(shape) * dtype.size()`.
        expected: usize,
        /// The length of the given data in bytes.
        found: usize,
    },
    /// `product(shape) * dtype.size()` does not fit in a `usize`.
    #[error("tensor `{name}`: shape {shape:?} of {dtype} has more bytes than memory can address")]
    ShapeOverflow {
        /// Tensor name.
        name: String,
        /// The given shape.
        shape: Vec<usize>,
        /// The given element type.
        dtype: DType,
    },
    /// A conversion was asked of a tensor whose element type does not allow it.
    #[error("tensor `{name}` holds {dtype} elements, which cannot be read as {wanted}")]
    WrongDType {
        /// Tensor name.
        name: String,
        /// The tensor's element type.
        dtype: DType,
        /// What the caller asked for.
        wanted: &'static str,
    },
}

/// The first NaN or infinity found by [`check_finite`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "tensor `{tensor}`: element {index} (at {position:?}) is {value}: the weights diverged \
     during training or the file is corrupt; go back to an earlier checkpoint"
)]
pub struct NonFinite {
    /// Tensor name.
    pub tensor: String,
    /// Index of the element in row-major (C) order.
    pub index: usize,
    /// The same index as a position in the tensor's shape.
    pub position: Vec<usize>,
    /// The value, decoded to `f32` (NaN, inf or -inf).
    pub value: f32,
}

/// A tensor table entry whose byte length is not `product(shape) * dtype size`, or whose
/// shape's byte count overflows: the one check of the lengths in the tables of the ADW and
/// safetensors readers, whose errors each add where the length came from.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "tensor `{name}`: shape {shape:?} of {dtype} needs {} bytes",
    match expected { Some(n) => n.to_string(), None => "more".to_string() }
)]
pub struct ShapeMismatch {
    /// Tensor name.
    pub name: String,
    /// The shape in the table.
    pub shape: Vec<u64>,
    /// The element type in the table.
    pub dtype: DType,
    /// `product(shape) * dtype size`, or `None` if that overflows.
    pub expected: Option<u64>,
    /// The byte length in the table.
    pub found: u64,
}

impl ShapeMismatch {
    /// The dimensions of `shape` when `length` is exactly their bytes of `dtype`; else the
    /// mismatch of the tensor `name`.
    pub(crate) fn check(
        name: &str,
        shape: &[u64],
        dtype: DType,
        length: u64,
    ) -> Result<Vec<usize>, ShapeMismatch> {
        let dims: Option<Vec<usize>> = shape.iter().map(|&d| usize::try_from(d).ok()).collect();
        let expected = dims
            .as_ref()
            .and_then(|d| byte_len(dtype, d))
            .map(|n| n as u64);
        match dims {
            Some(dims) if expected == Some(length) => Ok(dims),
            _ => Err(ShapeMismatch {
                name: name.to_string(),
                shape: shape.to_vec(),
                dtype,
                expected,
                found: length,
            }),
        }
    }
}

/// `product(shape) * dtype.size()`, or `None` on overflow.
pub(crate) fn byte_len(dtype: DType, shape: &[usize]) -> Option<usize> {
    shape
        .iter()
        .try_fold(dtype.size(), |acc, &d| acc.checked_mul(d))
}

/// A tensor borrowed from a file's bytes (or from any buffer): name, element type, shape and
/// little-endian data. Its data always holds exactly `product(shape)` elements.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorView<'a> {
    name: &'a str,
    dtype: DType,
    shape: &'a [usize],
    bytes: &'a [u8],
}

impl<'a> TensorView<'a> {
    /// A view of `bytes` as a tensor; fails unless `bytes` holds exactly `product(shape)`
    /// elements of `dtype`.
    pub fn new(
        name: &'a str,
        dtype: DType,
        shape: &'a [usize],
        bytes: &'a [u8],
    ) -> Result<Self, TensorError> {
        check_len(name, dtype, shape, bytes.len())?;
        Ok(TensorView {
            name,
            dtype,
            shape,
            bytes,
        })
    }

    /// Skips the length check that a reader has already made.
    pub(crate) fn checked(
        name: &'a str,
        dtype: DType,
        shape: &'a [usize],
        bytes: &'a [u8],
    ) -> Self {
        debug_assert_eq!(byte_len(dtype, shape), Some(bytes.len()));
        TensorView {
            name,
            dtype,
            shape,
            bytes,
        }
    }

    /// The tensor's name, e.g. `backbone.0.conv.weight`.
    pub fn name(&self) -> &'a str {
        self.name
    }

    /// The element type.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// The shape, outermost dimension first (row-major).
    pub fn shape(&self) -> &'a [usize] {
        self.shape
    }

    /// The raw little-endian data.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The number of elements, `product(shape)`.
    pub fn len(&self) -> usize {
        self.bytes.len() / self.dtype.size()
    }

    /// Whether the tensor has no elements (some dimension is zero).
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// The elements as `f32`: borrowed without a copy when the tensor is `F32` and its data is
    /// 4-byte aligned in memory on a little-endian machine, copied otherwise; `F16` and `BF16`
    /// are decoded exactly. Integer tensors give [`TensorError::WrongDType`].
    pub fn to_f32(&self) -> Result<Cow<'a, [f32]>, TensorError> {
        match self.dtype {
            DType::F32 => {
                if cfg!(target_endian = "little") {
                    if let Ok(values) = bytemuck::try_cast_slice::<u8, f32>(self.bytes) {
                        return Ok(Cow::Borrowed(values));
                    }
                }
                Ok(Cow::Owned(
                    self.bytes
                        .chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect(),
                ))
            }
            DType::F16 => Ok(Cow::Owned(self.halves().map(f16_to_f32).collect())),
            DType::BF16 => Ok(Cow::Owned(self.halves().map(bf16_to_f32).collect())),
            DType::U8 | DType::U64 | DType::I64 => Err(self.wrong_dtype("f32")),
        }
    }

    /// The elements of a `U64` tensor, borrowed where aligned as in [`TensorView::to_f32`].
    pub fn to_u64(&self) -> Result<Cow<'a, [u64]>, TensorError> {
        if self.dtype != DType::U64 {
            return Err(self.wrong_dtype("u64"));
        }
        if cfg!(target_endian = "little") {
            if let Ok(values) = bytemuck::try_cast_slice::<u8, u64>(self.bytes) {
                return Ok(Cow::Borrowed(values));
            }
        }
        Ok(Cow::Owned(
            self.bytes
                .chunks_exact(8)
                .map(|c| u64::from_le_bytes(c.try_into().expect("chunks of 8")))
                .collect(),
        ))
    }

    /// The elements of a `U8` tensor.
    pub fn as_u8(&self) -> Result<&'a [u8], TensorError> {
        if self.dtype != DType::U8 {
            return Err(self.wrong_dtype("u8"));
        }
        Ok(self.bytes)
    }

    /// The first NaN or infinity in row-major order, if any; integer tensors have none.
    pub fn first_non_finite(&self) -> Option<NonFinite> {
        let found = match self.dtype {
            DType::F32 => self
                .bytes
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .position(|b| b & 0x7f80_0000 == 0x7f80_0000)
                .map(|i| (i, self.f32_at(i))),
            DType::F16 => self
                .halves()
                .position(|h| h & 0x7c00 == 0x7c00)
                .map(|i| (i, self.f32_at(i))),
            DType::BF16 => self
                .halves()
                .position(|h| h & 0x7f80 == 0x7f80)
                .map(|i| (i, self.f32_at(i))),
            DType::U8 | DType::U64 | DType::I64 => None,
        };
        found.map(|(index, value)| NonFinite {
            tensor: self.name.to_string(),
            index,
            position: unravel(index, self.shape),
            value,
        })
    }

    /// An owned copy.
    pub fn to_tensor(&self) -> Tensor {
        Tensor {
            name: self.name.to_string(),
            dtype: self.dtype,
            shape: self.shape.to_vec(),
            data: self.bytes.to_vec(),
        }
    }

    fn halves(&self) -> impl Iterator<Item = u16> + 'a {
        self.bytes
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
    }

    fn f32_at(&self, i: usize) -> f32 {
        let s = self.dtype.size();
        let b = &self.bytes[i * s..(i + 1) * s];
        match self.dtype {
            DType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            DType::F16 => f16_to_f32(u16::from_le_bytes([b[0], b[1]])),
            DType::BF16 => bf16_to_f32(u16::from_le_bytes([b[0], b[1]])),
            DType::U8 | DType::U64 | DType::I64 => unreachable!("only float tensors are decoded"),
        }
    }

    fn wrong_dtype(&self, wanted: &'static str) -> TensorError {
        TensorError::WrongDType {
            name: self.name.to_string(),
            dtype: self.dtype,
            wanted,
        }
    }
}

fn unravel(mut index: usize, shape: &[usize]) -> Vec<usize> {
    let mut pos = vec![0; shape.len()];
    for (p, &d) in pos.iter_mut().zip(shape).rev() {
        *p = index % d;
        index /= d;
    }
    pos
}

fn check_len(name: &str, dtype: DType, shape: &[usize], found: usize) -> Result<(), TensorError> {
    match byte_len(dtype, shape) {
        None => Err(TensorError::ShapeOverflow {
            name: name.to_string(),
            shape: shape.to_vec(),
            dtype,
        }),
        Some(expected) if expected != found => Err(TensorError::DataLength {
            name: name.to_string(),
            shape: shape.to_vec(),
            dtype,
            expected,
            found,
        }),
        Some(_) => Ok(()),
    }
}

/// The first NaN or infinity among `tensors`, by tensor name and element index. The engine
/// calls this when it loads weights: a non-finite weight poisons every output downstream.
///
/// ```
/// use anchordist_weights::{check_finite, Tensor};
/// let t = Tensor::from_f32("head.bias", vec![3], &[0.5, f32::NAN, 1.0]).unwrap();
/// let err = check_finite([t.view()]).unwrap_err();
/// assert_eq!((err.tensor.as_str(), err.index), ("head.bias", 1));
/// ```
pub fn check_finite<'a>(
    tensors: impl IntoIterator<Item = TensorView<'a>>,
) -> Result<(), NonFinite> {
    match tensors.into_iter().find_map(|t| t.first_non_finite()) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// An owned tensor: name, element type, shape and little-endian data, always consistent.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tensor {
    name: String,
    dtype: DType,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl Tensor {
    /// A tensor from raw little-endian bytes; fails unless `data` holds exactly
    /// `product(shape)` elements of `dtype`.
    pub fn new(
        name: impl Into<String>,
        dtype: DType,
        shape: Vec<usize>,
        data: Vec<u8>,
    ) -> Result<Self, TensorError> {
        let name = name.into();
        check_len(&name, dtype, &shape, data.len())?;
        Ok(Tensor {
            name,
            dtype,
            shape,
            data,
        })
    }

    /// An `F32` tensor.
    pub fn from_f32(
        name: impl Into<String>,
        shape: Vec<usize>,
        values: &[f32],
    ) -> Result<Self, TensorError> {
        Self::from_f32_as(name, shape, values, DType::F32)
    }

    /// A float tensor stored as `dtype` (`F32`, `F16` or `BF16`), encoding with round to
    /// nearest, ties to even. Integer `dtype`s give [`TensorError::WrongDType`].
    pub fn from_f32_as(
        name: impl Into<String>,
        shape: Vec<usize>,
        values: &[f32],
        dtype: DType,
    ) -> Result<Self, TensorError> {
        let name = name.into();
        let data: Vec<u8> = match dtype {
            DType::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            DType::F16 => values
                .iter()
                .flat_map(|&v| f32_to_f16(v).to_le_bytes())
                .collect(),
            DType::BF16 => values
                .iter()
                .flat_map(|&v| f32_to_bf16(v).to_le_bytes())
                .collect(),
            DType::U8 | DType::U64 | DType::I64 => {
                return Err(TensorError::WrongDType {
                    name,
                    dtype,
                    wanted: "a float encoding of f32 values",
                })
            }
        };
        Self::new(name, dtype, shape, data)
    }

    /// A `U64` tensor.
    pub fn from_u64(
        name: impl Into<String>,
        shape: Vec<usize>,
        values: &[u64],
    ) -> Result<Self, TensorError> {
        let data = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        Self::new(name, DType::U64, shape, data)
    }

    /// A `U8` tensor.
    pub fn from_u8(
        name: impl Into<String>,
        shape: Vec<usize>,
        values: Vec<u8>,
    ) -> Result<Self, TensorError> {
        Self::new(name, DType::U8, shape, values)
    }

    /// The tensor's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The element type.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// The shape, outermost dimension first.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The raw little-endian data.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// A borrowed view, for the conversions of [`TensorView`].
    pub fn view(&self) -> TensorView<'_> {
        TensorView::checked(&self.name, self.dtype, &self.shape, &self.data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unravel_is_row_major() {
        assert_eq!(unravel(0, &[2, 3, 4]), [0, 0, 0]);
        assert_eq!(unravel(5, &[2, 3, 4]), [0, 1, 1]);
        assert_eq!(unravel(23, &[2, 3, 4]), [1, 2, 3]);
        assert_eq!(unravel(0, &[]), Vec::<usize>::new());
    }

    #[test]
    fn non_finite_found_in_every_float_dtype_at_its_position() {
        for dtype in [DType::F32, DType::F16, DType::BF16] {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let mut v = vec![1.0f32; 12];
                v[7] = bad;
                v[9] = f32::NAN; // later ones are not reported
                let t = Tensor::from_f32_as("w", vec![3, 4], &v, dtype).unwrap();
                let e = t.view().first_non_finite().unwrap();
                assert_eq!(
                    (e.index, e.position.as_slice()),
                    (7, &[1usize, 3][..]),
                    "{dtype}"
                );
                assert_eq!(e.value.to_bits() & 0xff80_0000, bad.to_bits() & 0xff80_0000);
            }
            let max = Tensor::from_f32_as("w", vec![2], &[65504.0, -1e-30], dtype).unwrap();
            assert_eq!(max.view().first_non_finite(), None, "{dtype}");
        }
    }

    #[test]
    fn to_f32_borrows_when_aligned_and_copies_when_not() {
        let mut storage = [0u32; 4];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut storage);
        bytes[1..5].copy_from_slice(&1.5f32.to_le_bytes());
        bytes[5..9].copy_from_slice(&(-2.0f32).to_le_bytes());
        bytes[12..16].copy_from_slice(&7.0f32.to_le_bytes());
        let misaligned = TensorView::new("x", DType::F32, &[2], &bytes[1..9]).unwrap();
        let copied = misaligned.to_f32().unwrap();
        assert!(matches!(copied, Cow::Owned(_)));
        assert_eq!(&*copied, &[1.5, -2.0]);
        let aligned = TensorView::new("y", DType::F32, &[1], &bytes[12..16]).unwrap();
        let borrowed = aligned.to_f32().unwrap();
        assert!(matches!(borrowed, Cow::Borrowed(_)));
        assert_eq!(&*borrowed, &[7.0]);
    }

    #[test]
    fn wrong_lengths_and_dtypes_are_refused() {
        assert!(matches!(
            Tensor::new("a", DType::F16, vec![3], vec![0; 5]),
            Err(TensorError::DataLength {
                expected: 6,
                found: 5,
                ..
            })
        ));
        assert!(matches!(
            Tensor::new("a", DType::U64, vec![usize::MAX, 2], vec![]),
            Err(TensorError::ShapeOverflow { .. })
        ));
        let t = Tensor::from_u8("rng", vec![2], vec![1, 2]).unwrap();
        assert!(matches!(
            t.view().to_f32(),
            Err(TensorError::WrongDType { .. })
        ));
        assert!(Tensor::from_f32_as("a", vec![1], &[1.0], DType::U8).is_err());
    }

    #[test]
    fn a_table_length_is_checked_against_its_shape_and_overflow_needs_more() {
        assert_eq!(
            ShapeMismatch::check("a", &[2, 3], DType::F16, 12),
            Ok(vec![2, 3])
        );
        assert_eq!(ShapeMismatch::check("a", &[], DType::F32, 4), Ok(vec![]));
        let short = ShapeMismatch::check("a", &[3], DType::F32, 8).unwrap_err();
        assert_eq!(short.expected, Some(12));
        assert_eq!(
            short.to_string(),
            "tensor `a`: shape [3] of F32 needs 12 bytes"
        );
        let huge = ShapeMismatch::check("b", &[u64::MAX, 2], DType::F32, 8).unwrap_err();
        assert_eq!((huge.expected, huge.found), (None, 8));
        assert!(huge.to_string().ends_with("needs more bytes"), "{huge}");
    }
}
