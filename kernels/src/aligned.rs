//! A growable f32 buffer that starts on a 64-byte cache line, for the matrices the kernels
//! read and write. The allocator places a large `Vec<f32>` 16 bytes past a page, so that each
//! 32-float row of a tile of C spans three cache lines instead of two, and two threads' bands
//! of columns share a line at their border: the packed GEMM at 256 x 1152 x 1920 ran 5-10%
//! faster on aligned operands (interleaved, same run), and inference at 1280x384 6% faster
//! with its tensors and workspace aligned (0.940 and 0.941 in two runs; at 416x128 and
//! 640x192 within the noise).

use std::fmt;
use std::ops::{Deref, DerefMut};

/// Floats in one cache line.
const LINE_FLOATS: usize = 16;

/// One cache line of floats: the unit of storage, so that the allocation is line-aligned.
#[derive(Clone, Copy, Default, PartialEq)]
#[repr(C, align(64))]
struct Line([f32; LINE_FLOATS]);

/// A `Vec<f32>` whose first value lies on a 64-byte boundary. Dereferences to `[f32]`.
#[derive(Clone, Default)]
pub struct AlignedVec {
    lines: Vec<Line>,
    len: usize,
}

impl AlignedVec {
    /// An empty buffer; allocates nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// `len` zeros.
    pub fn zeros(len: usize) -> Self {
        let mut v = Self::new();
        v.resize(len, 0.0);
        v
    }

    /// A copy of `values`.
    pub fn from_slice(values: &[f32]) -> Self {
        let mut v = Self::new();
        v.extend_from_slice(values);
        v
    }

    /// Sets the length to `len`, filling new values with `value`; keeps the allocation when it
    /// is large enough.
    pub fn resize(&mut self, len: usize, value: f32) {
        let old = self.len;
        self.set_len(len);
        if len > old {
            self[old..].fill(value);
        }
    }

    /// Sets the length to `len`; values past the old length are initialised but unspecified.
    fn set_len(&mut self, len: usize) {
        self.lines
            .resize(len.div_ceil(LINE_FLOATS), Line::default());
        self.len = len;
    }

    /// Makes room for `len` values in all without changing the length, so that growing to
    /// `len` later allocates nothing; fails, instead of aborting, when the memory cannot be
    /// had (for buffers whose size comes from a file or a configuration).
    pub fn try_reserve(&mut self, len: usize) -> Result<(), std::collections::TryReserveError> {
        let lines = len.div_ceil(LINE_FLOATS);
        self.lines
            .try_reserve_exact(lines.saturating_sub(self.lines.len()))
    }

    /// Sets the length to zero, keeping the allocation.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Appends `values`.
    pub fn extend_from_slice(&mut self, values: &[f32]) {
        let old = self.len;
        self.set_len(old + values.len());
        self[old..].copy_from_slice(values);
    }

    /// The values as a `Vec<f32>` (a copy).
    pub fn to_vec(&self) -> Vec<f32> {
        self.deref().to_vec()
    }
}

impl Deref for AlignedVec {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        // SAFETY: a `Line` is 16 f32s with no padding (repr(C), 64 bytes), so `lines` holds
        // `lines.len() * 16 >= len` initialised, contiguous f32s.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast(), self.len) }
    }
}

impl DerefMut for AlignedVec {
    fn deref_mut(&mut self) -> &mut [f32] {
        // SAFETY: as in `deref`, and `&mut self` makes the borrow unique.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast(), self.len) }
    }
}

impl PartialEq for AlignedVec {
    fn eq(&self, other: &Self) -> bool {
        self.deref() == other.deref()
    }
}

impl fmt::Debug for AlignedVec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.deref().fmt(f)
    }
}

impl<'a> IntoIterator for &'a AlignedVec {
    type Item = &'a f32;
    type IntoIter = std::slice::Iter<'a, f32>;

    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

impl<'a> IntoIterator for &'a mut AlignedVec {
    type Item = &'a mut f32;
    type IntoIter = std::slice::IterMut<'a, f32>;

    fn into_iter(self) -> Self::IntoIter {
        self.iter_mut()
    }
}

impl From<&[f32]> for AlignedVec {
    fn from(values: &[f32]) -> Self {
        Self::from_slice(values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn aligned(v: &AlignedVec) -> bool {
        (v.as_ptr() as usize).is_multiple_of(64)
    }

    #[test]
    fn starts_on_a_cache_line_whatever_its_length() {
        for len in [1, 15, 16, 17, 1000, 1 << 20] {
            let v = AlignedVec::zeros(len);
            assert_eq!(v.len(), len);
            assert!(aligned(&v), "len {len}");
            assert!(v.iter().all(|&x| x == 0.0));
        }
    }

    #[test]
    fn resizing_keeps_values_and_fills_new_ones() {
        let mut v = AlignedVec::from_slice(&[1.0, 2.0, 3.0]);
        v.resize(40, 7.0);
        assert_eq!(&v[..4], &[1.0, 2.0, 3.0, 7.0]);
        assert!(v[3..].iter().all(|&x| x == 7.0));
        v.resize(2, 0.0);
        assert_eq!(v.to_vec(), vec![1.0, 2.0]);
        // Growing again within the allocation overwrites what was cut off.
        v.resize(3, 9.0);
        assert_eq!(v.to_vec(), vec![1.0, 2.0, 9.0]);
        v.clear();
        assert!(v.is_empty());
        v.extend_from_slice(&[4.0; 33]);
        assert_eq!(v.len(), 33);
        assert!(aligned(&v));
    }

    #[test]
    fn compares_by_values_only() {
        let mut long = AlignedVec::zeros(100);
        long.resize(3, 0.0);
        assert_eq!(long, AlignedVec::zeros(3));
        assert_ne!(long, AlignedVec::from_slice(&[0.0, 0.0, 1.0]));
        assert_eq!(format!("{:?}", AlignedVec::from_slice(&[1.5])), "[1.5]");
    }
}
