//! Softmax over the channels of each image (the darknet19 classifier's last layer,
//! `[softmax]`).
//! Shapes: `[n, c, 1, 1]` -> `[n, c, 1, 1]`.

use super::{
    expect_same, shape_error, Backward, BuildContext, CfgContext, Earlier, Features, Forward,
    LayerKind, LayerOps, OnnxContext,
};
use crate::config::cfg::Section;
use crate::config::values::{check_keys, ungrouped};
use crate::config::ConfigError;
use crate::tensor::{Shape, ShapeError, Tensor};
use anchordist_weights::onnx::{Attribute, Node};

/// Softmax over channels.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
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
        anchordist_kernels::softmax::forward(x.data(), x.c(), y.data_mut());
        Ok(())
    }

    /// Adds the input gradient into `dx`, given the forward's output `y`.
    pub fn backward(&self, y: &Tensor, dy: &Tensor, dx: &mut Tensor) -> Result<(), ShapeError> {
        expect_same("softmax output gradient", y.shape(), dy.shape())?;
        expect_same("softmax input gradient", y.shape(), dx.shape())?;
        anchordist_kernels::softmax::backward(y.data(), dy.data(), y.c(), dx.data_mut());
        Ok(())
    }
}

impl LayerKind for Softmax {
    type Layer = Softmax;

    const NAMES: &'static [&'static str] = &["softmax", "soft"];

    fn read_cfg(s: &Section, _: &mut CfgContext<'_>) -> Result<Self, ConfigError> {
        check_keys(s, &["groups"])?;
        ungrouped(s)?;
        Ok(Softmax)
    }

    fn write_cfg(&self, _: &mut Section) {}

    fn output_features(&self, earlier: Earlier<'_, Features>) -> Result<Features, String> {
        Ok(*earlier.previous())
    }

    fn build(&self, _: BuildContext<'_>) -> Result<Self, String> {
        Ok(Softmax)
    }
}

impl LayerOps for Softmax {
    fn describe(&self) -> String {
        "softmax".into()
    }

    fn output_shape_for(&self, inputs: Earlier<'_, Shape>) -> Result<Shape, ShapeError> {
        self.output_shape(*inputs.previous())
    }

    fn run_forward(&mut self, pass: Forward<'_>) -> Result<(), ShapeError> {
        self.forward(pass.inputs.previous(), pass.output)
    }

    fn run_backward(&mut self, mut pass: Backward<'_>) -> Result<(), ShapeError> {
        let (y, dy) = (pass.output, pass.output_grad);
        pass.input_grad()
            .map_or(Ok(()), |dx| self.backward(y, dy, dx))
    }

    fn export_onnx(&self, onnx: OnnxContext<'_>) -> Result<(), String> {
        let node = Node::new("Softmax", onnx.name, &[onnx.input()], &[onnx.output])
            .with(Attribute::int("axis", 1));
        onnx.graph.nodes.push(node);
        Ok(())
    }
}
