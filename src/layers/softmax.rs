//! Softmax over the channels of each image (the darknet19 classifier's last layer).
//! Shapes: `[n, c, 1, 1]` -> `[n, c, 1, 1]`.

use super::{expect_same, shape_error};
use crate::tensor::{Shape, ShapeError, Tensor};

/// Softmax over channels.
#[derive(Debug, Clone, Copy, Default)]
pub struct Softmax;

impl Softmax {
    /// The output shape for an input shape: the same, which must have a 1x1 plane.
    pub fn output_shape(&self, x: Shape) -> Result<Shape, ShapeError> {
        if x[2] != 1 || x[3] != 1 {
            return Err(shape_error("softmax input", "[n, c, 1, 1]", x));
        }
        Ok(x)
    }

    /// `y = softmax(x)` per image.
    pub fn forward(&self, x: &Tensor, y: &mut Tensor) -> Result<(), ShapeError> {
        y.resize(self.output_shape(x.shape())?);
        kernels::softmax::forward(x.data(), x.c(), y.data_mut());
        Ok(())
    }

    /// Adds the input gradient into `dx`, given the forward's output `y`.
    pub fn backward(&self, y: &Tensor, dy: &Tensor, dx: &mut Tensor) -> Result<(), ShapeError> {
        expect_same("softmax output gradient", y.shape(), dy.shape())?;
        expect_same("softmax input gradient", y.shape(), dx.shape())?;
        kernels::softmax::backward(y.data(), dy.data(), y.c(), dx.data_mut());
        Ok(())
    }
}
