//! Reorg (YOLOv2's passthrough, Darknet's `[reorg]`): stride s moves each s x s block into
//! channels, in Darknet's order or as a plain space-to-depth.
//! Shapes: `[n, c, h, w]` -> `[n, c s^2, h / s, w / s]`.

use super::{
    expect_same, shape_error, Backward, BuildContext, CfgContext, Earlier, Features, Forward,
    LayerKind, LayerOps, OnnxContext,
};
use crate::config::cfg::Section;
use crate::config::values::{check_keys, choice, integer, structure, MAX_STRIDE};
use crate::config::ConfigError;
use crate::tensor::{Shape, ShapeError, Tensor};
pub use anchordist_kernels::reorg::ReorgKind;
use anchordist_weights::onnx::{Attribute, Node, Tensor as OnnxTensor};

/// A reorg's specification.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReorgSpec {
    /// Block size.
    pub stride: usize,
    /// Which permutation.
    pub kind: ReorgKind,
}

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
        if !anchordist_kernels::reorg::is_valid(self.kind, x[1], x[2], x[3], s) {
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
            self.source_indices = anchordist_kernels::reorg::source_indices(
                self.kind,
                x[0],
                x[1],
                x[2],
                x[3],
                self.stride,
            );
            self.planned_for = x;
        }
    }

    /// Permutes `x` into `y`.
    pub fn forward(&mut self, x: &Tensor, y: &mut Tensor) -> Result<(), ShapeError> {
        y.resize(self.output_shape(x.shape())?);
        self.plan(x.shape());
        anchordist_kernels::reorg::forward(&self.source_indices, x.data(), y.data_mut());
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
        anchordist_kernels::reorg::backward(&self.source_indices, dy.data(), dx.data_mut());
        Ok(())
    }
}

impl LayerKind for ReorgSpec {
    type Layer = Reorg;

    const NAMES: &'static [&'static str] = &["reorg"];

    fn read_cfg(s: &Section, context: &mut CfgContext<'_>) -> Result<Self, ConfigError> {
        check_keys(s, &["stride", "kind"])?;
        let stride = integer(s, "stride", 1, MAX_STRIDE, Some(1))?;
        let kinds = [
            ("darknet", ReorgKind::Darknet),
            ("space_to_depth", ReorgKind::SpaceToDepth),
        ];
        let kind = choice(s, "kind", &kinds, Some(ReorgKind::Darknet))?;
        let in_channels = context.earlier.previous().channels;
        if kind == ReorgKind::Darknet && !in_channels.is_multiple_of(stride * stride) {
            return Err(structure(
                s,
                format!(
                    "Darknet's reorg /{stride} needs input channels that are a multiple \
                     of {}, got {in_channels}; use kind=space_to_depth or change the \
                     filters before it",
                    stride * stride
                ),
            ));
        }
        Ok(Self { stride, kind })
    }

    fn write_cfg(&self, s: &mut Section) {
        s.push("stride", self.stride);
        // Darknet's kind is the default and stays implicit, so that Darknet reads the layer.
        if self.kind == ReorgKind::SpaceToDepth {
            s.push("kind", "space_to_depth");
        }
    }

    fn output_features(&self, earlier: Earlier<'_, Features>) -> Result<Features, String> {
        if self.stride == 0 {
            return Err("stride must be at least 1".into());
        }
        let input = earlier.previous();
        Ok(Features {
            channels: input
                .channels
                .saturating_mul(self.stride.saturating_mul(self.stride)),
            stride: input.stride.saturating_mul(self.stride),
        })
    }

    fn build(&self, _: BuildContext<'_>) -> Result<Reorg, String> {
        Ok(Reorg::new(self.stride, self.kind))
    }
}

impl LayerOps for Reorg {
    fn describe(&self) -> String {
        format!("reorg /{} {:?}", self.stride, self.kind)
    }

    fn output_shape_for(&self, inputs: Earlier<'_, Shape>) -> Result<Shape, ShapeError> {
        self.output_shape(*inputs.previous())
    }

    fn run_forward(&mut self, pass: Forward<'_>) -> Result<(), ShapeError> {
        self.forward(pass.inputs.previous(), pass.output)
    }

    fn run_backward(&mut self, mut pass: Backward<'_>) -> Result<(), ShapeError> {
        let dy = pass.output_grad;
        pass.input_grad().map_or(Ok(()), |dx| self.backward(dy, dx))
    }

    /// `Reshape`, `Transpose`, `Reshape` (`reorg_as_transpose`), for both kinds.
    fn export_onnx(&self, onnx: OnnxContext<'_>) -> Result<(), String> {
        let (name, x, y) = (onnx.name, onnx.input(), onnx.output);
        let [_, c, h, w] = onnx.input_shape();
        let (split, perm) = reorg_as_transpose(self.kind, c, h, w, self.stride);
        let (split_name, joined_name) = (format!("{name}.split"), format!("{name}.joined"));
        let (split_y, permuted) = (format!("{name}.blocks"), format!("{name}.permuted"));
        let graph = onnx.graph;
        graph
            .initializers
            .push(OnnxTensor::int64s(&split_name, &split));
        let joined = onnx.output_shape.map(|d| d as i64);
        graph
            .initializers
            .push(OnnxTensor::int64s(&joined_name, &joined));
        graph.nodes.push(Node::new(
            "Reshape",
            &split_y,
            &[x, &split_name],
            &[&split_y],
        ));
        graph.nodes.push(
            Node::new("Transpose", &permuted, &[&split_y], &[&permuted])
                .with(Attribute::ints("perm", &perm)),
        );
        graph
            .nodes
            .push(Node::new("Reshape", name, &[&permuted, &joined_name], &[y]));
        Ok(())
    }
}

/// The reorg of a `[1, c, h, w]` input as a reshape to the returned shape and a transpose by
/// the returned permutation (a reshape to the output shape follows).
///
/// Darknet's `reorg_cpu` reads the input's memory as `[c / s^2, h s, w s]`, that is
/// `[c2, j, dy, i, dx]` with `h2 = j s + dy` and `w2 = i s + dx`, and writes output element
/// `[k, j, i]` of a `[c, h, w]` view with `k = (dy s + dx) (c / s^2) + c2`: the transpose
/// `[dy, dx, c2, j, i]`. Space-to-depth splits `[c, h / s, dy, w / s, dx]` and gathers
/// channel `c s^2 + dy s + dx`: the transpose `[c, dy, dx, y, x]`.
fn reorg_as_transpose(
    kind: ReorgKind,
    c: usize,
    h: usize,
    w: usize,
    s: usize,
) -> ([i64; 6], [i64; 6]) {
    let [c, h, w, s] = [c, h, w, s].map(|v| v as i64);
    match kind {
        ReorgKind::Darknet => ([1, c / (s * s), h, s, w, s], [0, 3, 5, 1, 2, 4]),
        ReorgKind::SpaceToDepth => ([1, c, h / s, s, w / s, s], [0, 1, 3, 5, 2, 4]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reshape (row-major, so only the index arithmetic changes) and transpose of a flat
    /// `[1, c, h, w]` buffer, as an ONNX runtime runs them.
    fn reshape_transpose(x: &[f32], split: [i64; 6], perm: [i64; 6]) -> Vec<f32> {
        let split = split.map(|d| d as usize);
        let perm = perm.map(|p| p as usize);
        let out_dims = perm.map(|p| split[p]);
        let mut strides = [1usize; 6];
        for a in (0..5).rev() {
            strides[a] = strides[a + 1] * split[a + 1];
        }
        let mut y = Vec::with_capacity(x.len());
        let mut index = [0usize; 6];
        for _ in 0..x.len() {
            let source: usize = (0..6).map(|a| index[a] * strides[perm[a]]).sum();
            y.push(x[source]);
            for a in (0..6).rev() {
                index[a] += 1;
                if index[a] < out_dims[a] {
                    break;
                }
                index[a] = 0;
            }
        }
        y
    }

    #[test]
    fn reorg_as_reshape_and_transpose_is_the_kernels_permutation() {
        for kind in [ReorgKind::Darknet, ReorgKind::SpaceToDepth] {
            for (c, h, w, s) in [(4, 2, 2, 2), (8, 4, 6, 2), (18, 6, 3, 3), (64, 26, 8, 2)] {
                let x: Vec<f32> = (0..c * h * w).map(|v| v as f32).collect();
                let mut want = vec![0.0; x.len()];
                let src = anchordist_kernels::reorg::source_indices(kind, 1, c, h, w, s);
                anchordist_kernels::reorg::forward(&src, &x, &mut want);
                let (split, perm) = reorg_as_transpose(kind, c, h, w, s);
                assert_eq!(
                    reshape_transpose(&x, split, perm),
                    want,
                    "{kind:?} c {c} h {h} w {w} s {s}"
                );
            }
        }
    }
}
