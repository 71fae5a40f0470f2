//! Reorg (YOLOv2's passthrough): stride s moves each s x s block into channels.
//! Shapes: `[n, c, h, w]` -> `[n, c s^2, h / s, w / s]`.

use super::{expect_same, shape_error};
use crate::tensor::{Shape, ShapeError, Tensor};
pub use kernels::reorg::ReorgKind;

/// A reorg and the index map of the shape it last saw.
#[derive(Debug, Clone)]
pub struct Reorg {
    /// Block size.
    pub stride: usize,
    /// Darknet's permutation (for its pretrained weights) or the plain space-to-depth.
    pub kind: ReorgKind,
    /// For the shape in `planned_for`: the input index of every output value.
    source_indices: Vec<usize>,
    /// The input shape `source_indices` was computed for.
    planned_for: Shape,
}

impl Reorg {
    /// A reorg of the given semantics.
    pub fn new(stride: usize, kind: ReorgKind) -> Self {
        Self {
            stride,
            kind,
            source_indices: Vec::new(),
            planned_for: [0; 4],
        }
    }

    /// The output shape for an input shape.
    pub fn output_shape(&self, x: Shape) -> Result<Shape, ShapeError> {
        let s = self.stride;
        if !kernels::reorg::is_valid(self.kind, x[1], x[2], x[3], s) {
            let what = format!("reorg /{s} ({:?}) input", self.kind);
            let expected = match self.kind {
                ReorgKind::Darknet => {
                    format!("[n, c, h, w] with h, w multiples of {s} and c of {}", s * s)
                }
                ReorgKind::SpaceToDepth => format!("[n, c, h, w] with h, w multiples of {s}"),
            };
            return Err(shape_error(&what, expected, x));
        }
        Ok([x[0], x[1] * s * s, x[2] / s, x[3] / s])
    }

    fn plan(&mut self, x: Shape) {
        if self.planned_for != x {
            self.source_indices =
                kernels::reorg::source_indices(self.kind, x[0], x[1], x[2], x[3], self.stride);
            self.planned_for = x;
        }
    }

    /// Permutes `x` into `y`.
    pub fn forward(&mut self, x: &Tensor, y: &mut Tensor) -> Result<(), ShapeError> {
        y.resize(self.output_shape(x.shape())?);
        self.plan(x.shape());
        kernels::reorg::forward(&self.source_indices, x.data(), y.data_mut());
        Ok(())
    }

    /// Adds the output gradient, permuted back, into `dx`.
    pub fn backward(&mut self, dy: &Tensor, dx: &mut Tensor) -> Result<(), ShapeError> {
        expect_same(
            "reorg output gradient",
            self.output_shape(dx.shape())?,
            dy.shape(),
        )?;
        self.plan(dx.shape());
        kernels::reorg::backward(&self.source_indices, dy.data(), dx.data_mut());
        Ok(())
    }
}
