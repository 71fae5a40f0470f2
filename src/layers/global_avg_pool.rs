//! Global average pooling (the darknet19 classifier's `[avgpool]`).
//! Shapes: `[n, c, h, w]` -> `[n, c, 1, 1]`.

use super::{
    expect_same, Backward, BuildContext, CfgContext, Earlier, Features, Forward, LayerKind,
    LayerOps, OnnxContext,
};
use crate::config::cfg::Section;
use crate::config::values::check_keys;
use crate::config::ConfigError;
use crate::tensor::{Shape, ShapeError, Tensor};
use anchordist_weights::onnx::Node;

/// Averages each plane to one value.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GlobalAvgPool;

impl GlobalAvgPool {
    /// The output shape for an input shape.
    pub fn output_shape(&self, x: Shape) -> Shape {
        [x[0], x[1], 1, 1]
    }

    /// `y[b, c] = mean of x[b, c, :, :]`.
    pub fn forward(&self, x: &Tensor, y: &mut Tensor) {
        y.resize(self.output_shape(x.shape()));
        anchordist_kernels::pool::global_avg_pool_forward(x.data(), x.h() * x.w(), y.data_mut());
    }

    /// Spreads each output gradient evenly over its plane, adding into `dx`.
    pub fn backward(&self, dy: &Tensor, dx: &mut Tensor) -> Result<(), ShapeError> {
        expect_same(
            "global average pool output gradient",
            self.output_shape(dx.shape()),
            dy.shape(),
        )?;
        let plane = dx.h() * dx.w();
        anchordist_kernels::pool::global_avg_pool_backward(dy.data(), plane, dx.data_mut());
        Ok(())
    }
}

impl LayerKind for GlobalAvgPool {
    type Layer = GlobalAvgPool;

    const NAMES: &'static [&'static str] = &["avgpool", "avg"];

    fn read_cfg(s: &Section, _: &mut CfgContext<'_>) -> Result<Self, ConfigError> {
        check_keys(s, &[])?;
        Ok(GlobalAvgPool)
    }

    fn write_cfg(&self, _: &mut Section) {}

    fn output_features(&self, earlier: Earlier<'_, Features>) -> Result<Features, String> {
        Ok(*earlier.previous())
    }

    fn build(&self, _: BuildContext<'_>) -> Result<Self, String> {
        Ok(GlobalAvgPool)
    }
}

impl LayerOps for GlobalAvgPool {
    fn describe(&self) -> String {
        "avgpool".into()
    }

    fn output_shape_for(&self, inputs: Earlier<'_, Shape>) -> Result<Shape, ShapeError> {
        Ok(self.output_shape(*inputs.previous()))
    }

    fn run_forward(&mut self, pass: Forward<'_>) -> Result<(), ShapeError> {
        self.forward(pass.inputs.previous(), pass.output);
        Ok(())
    }

    fn run_backward(&mut self, mut pass: Backward<'_>) -> Result<(), ShapeError> {
        let dy = pass.output_grad;
        pass.input_grad().map_or(Ok(()), |dx| self.backward(dy, dx))
    }

    fn export_onnx(&self, onnx: OnnxContext<'_>) -> Result<(), String> {
        let node = Node::new(
            "GlobalAveragePool",
            onnx.name,
            &[onnx.input()],
            &[onnx.output],
        );
        onnx.graph.nodes.push(node);
        Ok(())
    }
}
