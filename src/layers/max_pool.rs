//! Max pooling with Darknet's geometry (2x2 stride 2 halves; 2x2 stride 1 keeps the size),
//! Darknet's `[maxpool]`.
//! Shapes: `[n, c, h, w]` -> `[n, c, (h + size - 1 - size) / stride + 1, ...]`.

use super::{
    expect_same, shape_error, Backward, BuildContext, CfgContext, Earlier, Features, Forward,
    LayerKind, LayerOps, Mode, OnnxContext,
};
use crate::config::cfg::Section;
use crate::config::values::{check_keys, integer, MAX_KERNEL, MAX_STRIDE};
use crate::config::ConfigError;
use crate::tensor::{Shape, ShapeError, Tensor};
use anchordist_kernels::pool::{max_pool_backward, max_pool_forward, PoolGeometry};
use anchordist_kernels::Par;
use anchordist_weights::onnx::{Attribute, Node};

/// A max pool's specification.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MaxPoolSpec {
    /// Window size.
    pub size: usize,
    /// Stride.
    pub stride: usize,
}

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

impl LayerKind for MaxPoolSpec {
    type Layer = MaxPool;

    const NAMES: &'static [&'static str] = &["maxpool", "max"];

    fn read_cfg(s: &Section, _: &mut CfgContext<'_>) -> Result<Self, ConfigError> {
        check_keys(s, &["size", "stride"])?;
        // Darknet's defaults: stride 1, size = stride.
        let stride = integer(s, "stride", 1, MAX_STRIDE, Some(1))?;
        let size = integer(s, "size", 1, MAX_KERNEL, Some(stride))?;
        Ok(Self { size, stride })
    }

    fn write_cfg(&self, s: &mut Section) {
        s.push("size", self.size);
        s.push("stride", self.stride);
    }

    fn output_features(&self, earlier: Earlier<'_, Features>) -> Result<Features, String> {
        if self.size == 0 || self.stride == 0 {
            return Err("size and stride must be at least 1".into());
        }
        let input = earlier.previous();
        Ok(Features {
            channels: input.channels,
            stride: input.stride.saturating_mul(self.stride),
        })
    }

    fn build(&self, _: BuildContext<'_>) -> Result<MaxPool, String> {
        Ok(MaxPool::new(self.size, self.stride))
    }
}

impl LayerOps for MaxPool {
    fn describe(&self) -> String {
        format!("maxpool {0}x{0}/{1}", self.size, self.stride)
    }

    fn output_shape_for(&self, inputs: Earlier<'_, Shape>) -> Result<Shape, ShapeError> {
        self.output_shape(*inputs.previous())
    }

    fn run_forward(&mut self, pass: Forward<'_>) -> Result<(), ShapeError> {
        self.forward(pass.par, pass.mode, pass.inputs.previous(), pass.output)
    }

    /// The only writer of its input gradient (the next layer of a tensor no route reads) sets
    /// it instead of clearing it and adding.
    fn may_overwrite_input_gradient(&self) -> bool {
        true
    }

    fn run_backward(&mut self, mut pass: Backward<'_>) -> Result<(), ShapeError> {
        let (par, dy, accumulate) = (pass.par, pass.output_grad, pass.accumulate);
        pass.input_grad()
            .map_or(Ok(()), |dx| self.backward(par, dy, dx, accumulate))
    }

    /// Darknet's padding (`size - 1` in total, half of it, rounded down, before) as ONNX's
    /// explicit pads.
    fn export_onnx(&self, onnx: OnnxContext<'_>) -> Result<(), String> {
        let x = onnx.input_shape();
        let g = PoolGeometry::darknet(x[2], x[3], self.size, self.stride);
        let (before, after) = ((g.pad / 2) as i64, (g.pad - g.pad / 2) as i64);
        onnx.graph.nodes.push(
            Node::new("MaxPool", onnx.name, &[onnx.input()], &[onnx.output])
                .with(Attribute::ints("kernel_shape", &[self.size as i64; 2]))
                .with(Attribute::ints("strides", &[self.stride as i64; 2]))
                .with(Attribute::ints("pads", &[before, before, after, after])),
        );
        Ok(())
    }
}
