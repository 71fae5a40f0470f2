//! Max pooling with Darknet's geometry (2x2 stride 2 halves; 2x2 stride 1 keeps the size).
//! Shapes: `[n, c, h, w]` -> `[n, c, (h + size - 1 - size) / stride + 1, ...]`.

use super::{expect_same, shape_error, Mode};
use crate::tensor::{Shape, ShapeError, Tensor};
use kernels::pool::{max_pool_backward, max_pool_forward, PoolGeometry};
use kernels::Par;

/// A max pool, and the positions of its maxima from the last training forward.
#[derive(Debug, Clone)]
pub struct MaxPool {
    /// Window size.
    pub size: usize,
    /// Step between windows.
    pub stride: usize,
    /// Cached by a training forward: for each output, the index within its plane of the input
    /// it came from.
    argmax: Vec<u32>,
}

impl MaxPool {
    /// A pool with Darknet's default padding.
    pub fn new(size: usize, stride: usize) -> Self {
        Self {
            size,
            stride,
            argmax: Vec::new(),
        }
    }

    fn geometry(&self, x: Shape) -> Result<PoolGeometry, ShapeError> {
        let g = PoolGeometry::darknet(x[2], x[3], self.size, self.stride);
        if !g.is_valid() || x[2] * x[3] > u32::MAX as usize {
            let what = format!("maxpool {0}x{0}/{1} input", self.size, self.stride);
            return Err(shape_error(&what, "[n, c, h, w] with h, w >= 1", x));
        }
        Ok(g)
    }

    /// The output shape for an input shape.
    pub fn output_shape(&self, x: Shape) -> Result<Shape, ShapeError> {
        let g = self.geometry(x)?;
        Ok([x[0], x[1], g.out_h(), g.out_w()])
    }

    /// Pools `x` into `y`, recording the maxima's positions when training.
    pub fn forward(
        &mut self,
        par: Par,
        mode: Mode,
        x: &Tensor,
        y: &mut Tensor,
    ) -> Result<(), ShapeError> {
        let g = self.geometry(x.shape())?;
        y.resize(self.output_shape(x.shape())?);
        let planes = x.n() * x.c();
        let argmax = match mode {
            Mode::Train => {
                self.argmax.resize(y.data().len(), 0);
                Some(self.argmax.as_mut_slice())
            }
            Mode::Inference => None,
        };
        max_pool_forward(par, &g, planes, x.data(), y.data_mut(), argmax);
        Ok(())
    }

    /// Adds each output gradient onto the input its maximum came from in the last training
    /// forward; without `accumulate`, overwrites `dx` with that (zero elsewhere).
    pub fn backward(
        &self,
        par: Par,
        dy: &Tensor,
        dx: &mut Tensor,
        accumulate: bool,
    ) -> Result<(), ShapeError> {
        let g = self.geometry(dx.shape())?;
        expect_same(
            "maxpool output gradient",
            self.output_shape(dx.shape())?,
            dy.shape(),
        )?;
        if self.argmax.len() != dy.data().len() {
            return Err(shape_error(
                "maxpool backward (no training forward of this shape)",
                format!("{} outputs", self.argmax.len()),
                dy.shape(),
            ));
        }
        let planes = dx.n() * dx.c();
        let (dy, dx) = (dy.data(), dx.data_mut());
        max_pool_backward(par, &g, planes, &self.argmax, dy, dx, accumulate);
        Ok(())
    }
}
