//! Global average pooling (the darknet19 classifier's `[avgpool]`).
//! Shapes: `[n, c, h, w]` -> `[n, c, 1, 1]`.

use super::expect_same;
use crate::tensor::{Shape, ShapeError, Tensor};

/// Averages each plane to one value.
#[derive(Debug, Clone, Copy, Default)]
pub struct GlobalAvgPool;

impl GlobalAvgPool {
    /// The output shape for an input shape.
    pub fn output_shape(&self, x: Shape) -> Shape {
        [x[0], x[1], 1, 1]
    }

    /// `y[b, c] = mean of x[b, c, :, :]`.
    pub fn forward(&self, x: &Tensor, y: &mut Tensor) {
        y.resize(self.output_shape(x.shape()));
        kernels::pool::global_avg_pool_forward(x.data(), x.h() * x.w(), y.data_mut());
    }

    /// Spreads each output gradient evenly over its plane, adding into `dx`.
    pub fn backward(&self, dy: &Tensor, dx: &mut Tensor) -> Result<(), ShapeError> {
        expect_same(
            "global average pool output gradient",
            self.output_shape(dx.shape()),
            dy.shape(),
        )?;
        let plane = dx.h() * dx.w();
        kernels::pool::global_avg_pool_backward(dy.data(), plane, dx.data_mut());
        Ok(())
    }
}
