//! A small owned f32 tensor in NCHW layout, with shape checks and borrowed views.

use anchordist_kernels::aligned::AlignedVec;
use std::fmt;

/// A shape `[n, c, h, w]`: batch, channels, height, width.
pub type Shape = [usize; 4];

/// An error for a tensor or layer whose shapes disagree; the message names both.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what}: expected shape {expected}, got {got}")]
pub struct ShapeError {
    /// What was being checked, e.g. `conv3x3-64 input`.
    pub what: String,
    /// The shape that was required, written as `[n, c, h, w]` with `?` for free dimensions.
    pub expected: String,
    /// The shape that was given.
    pub got: String,
}

/// Writes a shape as `[n, c, h, w]`.
pub fn shape_string(shape: Shape) -> String {
    format!("[{}, {}, {}, {}]", shape[0], shape[1], shape[2], shape[3])
}

/// Fails with a [`ShapeError`] naming `what` unless `len` values fill `shape`.
fn check_length(what: &str, shape: Shape, len: usize) -> Result<(), ShapeError> {
    let want = shape.iter().product::<usize>();
    if len == want {
        return Ok(());
    }
    Err(ShapeError {
        what: what.into(),
        expected: format!("{want} values for {}", shape_string(shape)),
        got: format!("{len} values"),
    })
}

/// Owned NCHW f32 data, starting on a cache line (see [`AlignedVec`]).
#[derive(Clone, Default, PartialEq)]
pub struct Tensor {
    shape: Shape,
    data: AlignedVec,
}

impl fmt::Debug for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Tensor{}", shape_string(self.shape))
    }
}

impl Tensor {
    /// A tensor of zeros.
    pub fn zeros(shape: Shape) -> Self {
        Self {
            shape,
            data: AlignedVec::zeros(shape.iter().product()),
        }
    }

    /// A tensor of `data`, which must hold exactly `n * c * h * w` values (copied into
    /// aligned storage; [`Tensor::from_aligned`] takes such storage as it is).
    pub fn from_vec(shape: Shape, data: Vec<f32>) -> Result<Self, ShapeError> {
        check_length("Tensor::from_vec", shape, data.len())?;
        let data = AlignedVec::from_slice(&data);
        Ok(Self { shape, data })
    }

    /// A tensor of `data`, which must hold exactly `n * c * h * w` values.
    pub fn from_aligned(shape: Shape, data: AlignedVec) -> Result<Self, ShapeError> {
        check_length("Tensor::from_aligned", shape, data.len())?;
        Ok(Self { shape, data })
    }

    /// `[n, c, h, w]`.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// Batch size.
    pub fn n(&self) -> usize {
        self.shape[0]
    }

    /// Channels.
    pub fn c(&self) -> usize {
        self.shape[1]
    }

    /// Height.
    pub fn h(&self) -> usize {
        self.shape[2]
    }

    /// Width.
    pub fn w(&self) -> usize {
        self.shape[3]
    }

    /// Values of one image, `c * h * w`.
    pub fn image_len(&self) -> usize {
        self.shape[1] * self.shape[2] * self.shape[3]
    }

    /// All values, NCHW order.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// All values, NCHW order, writable.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Image `i` of the batch as a `[c, h, w]` slice.
    pub fn image(&self, i: usize) -> &[f32] {
        let len = self.image_len();
        &self.data[i * len..(i + 1) * len]
    }

    /// Image `i` of the batch, writable.
    pub fn image_mut(&mut self, i: usize) -> &mut [f32] {
        let len = self.image_len();
        &mut self.data[i * len..(i + 1) * len]
    }

    /// Changes the shape, reusing the allocation when it is large enough; contents are
    /// unspecified afterwards. Workspaces call this once per input shape.
    pub fn resize(&mut self, shape: Shape) {
        self.shape = shape;
        self.data.resize(shape.iter().product(), 0.0);
    }

    /// Makes room for `shape`'s values, so that [`Tensor::resize`] to it allocates nothing;
    /// fails, instead of aborting, when the memory cannot be had.
    pub fn try_reserve(&mut self, shape: Shape) -> Result<(), std::collections::TryReserveError> {
        self.data.try_reserve(shape.iter().product())
    }

    /// Copies `other`'s shape and values into this tensor, reusing its allocation.
    pub fn copy_from(&mut self, other: &Tensor) {
        self.shape = other.shape;
        self.data.clear();
        self.data.extend_from_slice(&other.data);
    }

    /// Sets every value to zero, on `par`'s threads where the tensor is large.
    pub fn fill_zero(&mut self, par: anchordist_kernels::Par) {
        anchordist_kernels::zero(par, &mut self.data);
    }

    /// Fails with a [`ShapeError`] naming `what` unless the shape is `expected`, where
    /// `None` entries match anything.
    pub fn expect_shape(&self, what: &str, expected: [Option<usize>; 4]) -> Result<(), ShapeError> {
        let matches = expected
            .iter()
            .zip(self.shape)
            .all(|(e, s)| e.is_none_or(|e| e == s));
        if matches {
            return Ok(());
        }
        let dims: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("?".to_string(), |e| e.to_string()))
            .collect();
        Err(ShapeError {
            what: what.to_string(),
            expected: format!("[{}]", dims.join(", ")),
            got: shape_string(self.shape),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_vec_checks_the_length() {
        assert!(Tensor::from_vec([1, 2, 2, 2], vec![0.0; 8]).is_ok());
        let e = Tensor::from_vec([1, 2, 2, 2], vec![0.0; 7]).unwrap_err();
        assert!(e.to_string().contains("[1, 2, 2, 2]"), "{e}");
        let e = Tensor::from_aligned([1, 2, 2, 2], AlignedVec::zeros(9)).unwrap_err();
        assert!(e.to_string().contains("from_aligned") && e.to_string().contains("9 values"));
        let t = Tensor::from_aligned([1, 1, 2, 2], AlignedVec::from_slice(&[1.0, 2.0, 3.0, 4.0]));
        assert_eq!(t.unwrap().data(), &[1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn expect_shape_names_both_shapes() {
        let t = Tensor::zeros([2, 3, 4, 5]);
        assert!(t.expect_shape("x", [None, Some(3), None, None]).is_ok());
        let e = t
            .expect_shape("conv input", [None, Some(16), None, None])
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "conv input: expected shape [?, 16, ?, ?], got [2, 3, 4, 5]"
        );
    }

    #[test]
    fn image_views_address_one_image() {
        let mut t = Tensor::zeros([2, 1, 2, 2]);
        t.image_mut(1).fill(1.0);
        assert_eq!(t.image(0), &[0.0; 4]);
        assert_eq!(t.image(1), &[1.0; 4]);
    }
}
